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


def test_importing_the_submodules_keeps_the_phase_functions():
    import sensei
    import sensei.annotate.store  # noqa: F401  (the subpackage named like the phase)
    import sensei.pipeline  # noqa: F401
    from sensei.annotate.store import LabelStore
    from sensei.pipeline import Pipeline

    import sensei.annotate.store as store_module  # every import form of the submodules still works
    from sensei import phases

    assert callable(sensei.annotate) and callable(sensei.pipeline)
    assert store_module.LabelStore is LabelStore and sensei.pipeline.Pipeline is Pipeline
    with pytest.raises(TypeError, match="missing 1 required positional argument: 'run_dir'"):
        sensei.annotate()  # the call reaches sensei.phases.annotate
    assert phases.annotate.__name__ == "annotate"
