"""The README's own-env and own-VLM-server examples, run as written (issue 34, items 9, 11, 12, 18):
the example env through `sensei env-check` and a short pipeline labelled by the example server, then
the trained policy's predict given the env's raw observation."""

import os
import re
import socket
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def section(title: str) -> str:
    text = README.read_text()
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end]


def blocks(text: str, lang: str) -> list[tuple[str, str]]:
    """(the text before, the code) of each ```lang block."""
    out, pos = [], 0
    for match in re.finditer(rf"```{lang}\n(.*?)```", text, re.S):
        out.append((text[pos:match.start()], match.group(1)))
        pos = match.end()
    return out


def write_examples(folder: Path) -> list[str]:
    """Write each section's python example under the file name the README gives it; returns the bash lines."""
    script = []
    for title in ("Your own environment", "Your own VLM server"):
        text = section(title)
        (before, code), = blocks(text, "python")
        name = re.findall(r"`([\w.]+\.py)`", before)[-1]
        (folder / name).write_text(code)
        script += [code for _, code in blocks(text, "bash")]
    return script


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_the_example_server_and_env_are_short():
    folder_lines = {}
    for title in ("Your own environment", "Your own VLM server"):
        (_, code), = blocks(section(title), "python")
        folder_lines[title] = len(code.splitlines())
    assert folder_lines["Your own environment"] <= 36 and folder_lines["Your own VLM server"] <= 34


@pytest.fixture(scope="module")
def readme_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme")
    script = "\n".join(write_examples(folder)).replace(":8000", f":{(port := free_port())}").replace(
        "toy_vlm_server.py 8000", f"toy_vlm_server.py {port}")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("PYTHONPATH", None)  # the README sets it
    result = subprocess.run(["bash", "-e", "-c", script], cwd=folder, env=env, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return folder, result.stdout


def test_the_readme_examples_run_as_written(readme_run):
    folder, out = readme_run
    assert "env-check gym:gemroom:GemRoom-v0" in out and "steps/s" in out
    db = sqlite3.connect(folder / "runs/gemroom/collect/annotations/openai/labels.sqlite")
    statuses = dict(db.execute("SELECT status, COUNT(*) FROM pairs GROUP BY status"))
    labels = dict(db.execute("SELECT label, COUNT(*) FROM pairs WHERE status = 'done' GROUP BY label"))
    assert statuses == {"done": 100} and len(labels) >= 2  # the server's rule, not one answer for all
    assert "[pipeline:finetune] running" not in out and "[pipeline:finetune] not needed" in out
    report = (folder / "runs/gemroom/report/report.md").read_text()
    for table in re.findall(r"((?:^\|.*\|\n)+)", report, re.M):
        widths = {row.count("|") for row in table.splitlines()}
        assert len(widths) == 1, table  # header, separator and rows have as many cells
    assert "interactions.png" not in report and "reports no interactions" in report


def test_predict_given_the_raw_observation_names_what_it_expects(readme_run, monkeypatch):
    import sensei
    from sensei.errors import SenseiError

    folder, _ = readme_run
    monkeypatch.syspath_prepend(str(folder))
    policy = sensei.load_policy(folder / "runs/gemroom/explore/sensei-s0", which="explore")
    env = policy.make_env()
    try:
        obs, _ = env.reset(seed=0)
        raw, _ = env.gym_env.reset(seed=0)  # GemRoom's own 4 numbers
        frame = env.render()
    finally:
        env.close()
    for wrong in (raw, frame, {"vector": obs["vector"]}, {**obs, "image": obs["image"][:32]}):
        with pytest.raises(SenseiError) as caught:
            policy.predict(wrong)
        message = str(caught.value)
        assert "'image': uint8 (64, 64, 3)" in message and "'vector': float32 (4,)" in message
        assert "policy.make_env()" in message
    action, _ = policy.predict(obs)
    assert 0 <= int(action) < 4
    actions, _ = policy.predict({k: np.stack([v, v]) for k, v in obs.items()})
    assert np.shape(actions) == (2,)


def test_eval_of_a_checkpoint_that_does_not_fit_the_config_names_both(readme_run, tmp_path, monkeypatch, capsys):
    import shutil

    from sensei.cli import main
    from sensei.config import read_config, save_config

    folder, _ = readme_run
    monkeypatch.syspath_prepend(str(folder))
    run = tmp_path / "edited"
    shutil.copytree(folder / "runs/gemroom/explore/sensei-s0", run)
    cfg = read_config(run / "config.yaml")
    cfg.agent.deter *= 2  # edited after training
    save_config(cfg, run / "config.yaml")
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert f"{run / 'checkpoints' / 'latest.pt'} does not match" in err and str(run / "config.yaml") in err
    assert len(err.strip().splitlines()) == 1
