"""The public API: the README's Python example runs as written, and `help(sensei)` lists the API."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("minigrid")

README = Path(__file__).resolve().parents[1] / "README.md"


def _readme_example() -> str:
    match = re.search(r"<!-- api-example -->\s*```python\n(.*?)```", README.read_text(), re.S)
    assert match, "README.md lost its <!-- api-example --> block"
    return match.group(1)


def test_the_readme_python_example_runs_as_written(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    exec(compile(_readme_example(), "README.md", "exec"), {})
    labels_done, accuracy, explored, baseline, finetuned = capsys.readouterr().out.split()[-5:]
    assert int(labels_done) == 150 and 0.0 <= float(accuracy) <= 1.0
    assert (int(explored), int(baseline), int(finetuned)) == (120, 120, 48)
    root = tmp_path / "runs" / "api"
    assert (root / "collect" / "motif" / "metadata.json").exists()
    assert (root / "sensei" / "finetune-reward" / "checkpoints" / "latest.pt").exists()


def test_help_of_the_package_lists_the_api():
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    out = subprocess.run([sys.executable, "-c", "import sensei; help(sensei)"], capture_output=True, text=True,
                         env=env, timeout=120, check=True).stdout
    import sensei

    for name in sensei.__all__:
        assert re.search(rf"\b{name}\b", out), name
    for name in ("make_env", "list_envs", "load_config", "collect", "annotate", "distill", "explore", "finetune",
                 "reannotate", "pipeline", "Agent", "Config"):
        assert name in sensei.__all__


def test_the_phases_are_plain_functions_of_one_shape():
    import inspect

    import sensei
    import sensei.labeling.store  # noqa: F401  (importing the subpackages leaves the phases as they are)
    import sensei.stages  # noqa: F401

    for name in ("collect", "explore", "train", "annotate", "distill", "finetune", "reannotate", "pipeline", "demo"):
        phase = getattr(sensei, name)
        assert inspect.isfunction(phase) and phase.__name__ == name, name
        params = list(inspect.signature(phase).parameters.values())
        assert [p.name for p in params[:2]] == ["run_dir", "cfg"], name
        assert all(p.kind in (p.KEYWORD_ONLY, p.VAR_KEYWORD) for p in params[2:]), name
        assert inspect.signature(phase).return_annotation.endswith("Result"), name
        assert phase.__doc__, name
    for name in ("RunResult", "AnnotateResult", "TrainResult", "ReannotateResult", "PipelineResult"):
        assert getattr(sensei, name).__module__ == "sensei.results"


def test_a_config_passed_as_run_dir_names_the_order():
    import sensei

    cfg = sensei.load_config("debug")
    for name in ("collect", "explore", "train", "pipeline"):
        with pytest.raises(TypeError, match=rf"the order is run_dir first: {name}\(run_dir, cfg\)"):
            getattr(sensei, name)(cfg, "runs/x", **({"motif": "m"} if name == "explore" else {}))
    with pytest.raises(TypeError, match="cfg must be a Config or None, got int"):
        sensei.finetune("runs/x", 2000, task="reward", steps=10)
