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
