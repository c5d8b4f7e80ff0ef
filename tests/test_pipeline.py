"""The whole pipeline at debug size, end to end, and again after an interruption in a stage."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("minigrid")

from sensei.cli import main  # noqa: E402
from sensei.config import (
    load_config,  # noqa: E402
    read_config,  # noqa: E402
)
from sensei.data import chunks  # noqa: E402
from sensei.errors import ConfigError  # noqa: E402
from sensei.rundir import RunFolder  # noqa: E402
from sensei.stages import Pipeline  # noqa: E402

FLAGS = ["--env", "minigrid:DoorKey-5x5", "--preset", "debug", "--set", "env.max_steps=40",
         "--set", "run.prefill=48", "--set", "agent.train_ratio=8", "--collect-steps", "200", "--pairs", "150",
         "--distill-epochs", "2", "--explore-steps", "120", "--finetune-steps", "48", "--no-progress"]


def test_pipeline_end_to_end_then_resume_after_an_interrupted_stage(tmp_path, capsys, monkeypatch):
    root = tmp_path / "pipe"
    # Interrupt the explore stage on its first sensei run: the stages before it must be kept.
    import sensei.run as run_module

    original = run_module.TrainingRun.run
    calls = {"n": 0}

    def interrupted(self):
        calls["n"] += 1
        if calls["n"] == 2:  # 1 = collect, 2 = the first exploration run
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(run_module.TrainingRun, "run", interrupted)
    assert main(["pipeline", "--run-dir", str(root), *FLAGS]) == 130
    state = json.loads((root / "pipeline.json").read_text())
    assert state["done"] == ["collect", "annotate", "distill"]
    monkeypatch.setattr(run_module.TrainingRun, "run", original)

    assert main(["pipeline", "--run-dir", str(root), *FLAGS]) == 0
    out = capsys.readouterr().out
    assert "[pipeline:collect] complete, skipped" in out and "[pipeline:distill] complete, skipped" in out
    state = json.loads((root / "pipeline.json").read_text())
    assert state["done"] == ["collect", "annotate", "distill", "explore", "finetune", "report"]
    assert RunFolder(root / "collect").counters()["env_steps"] == 200
    for method in ("sensei", "p2e"):
        assert RunFolder(root / "explore" / f"{method}-s0").counters()["env_steps"] == 120
    for method in ("sensei", "p2e", "scratch"):
        assert RunFolder(root / "finetune" / f"{method}-s0").counters()["env_steps"] == 48
    # SENSEI stored R_psi's r_sem for every step it took.
    sensei_chunks = [chunks.load_chunk(p) for p in chunks.list_chunks(root / "explore" / "sensei-s0")]
    assert all("r_sem" in c for c in sensei_chunks)
    assert not any("r_sem" in chunks.load_chunk(p) for p in chunks.list_chunks(root / "explore" / "p2e-s0"))
    report = (root / "report" / "report.md").read_text()
    for png in ("interactions.png", "task_reward.png", "finetune.png", "r_sem_episode.png"):
        assert (root / "report" / png).stat().st_size > 5000
        assert png in report
    assert "| sensei | 1 |" in report and "| p2e | 1 |" in report
    # Open-loop predictions of SENSEI's world model (40-step episodes: 5 observed + 22 imagined) and
    # both methods' coverage maps.
    for picture in ("openloop-SENSEI/openloop.png", "openloop-SENSEI/openloop.gif", "coverage.png"):
        assert (root / "report" / picture).stat().st_size > 5000
        assert f"({picture})" in report
    assert json.loads((root / "report" / "openloop-SENSEI" / "openloop.json").read_text())["imagined"] == 22

    # A third run has nothing left to do.
    assert main(["pipeline", "--run-dir", str(root), *FLAGS]) == 0
    assert "[pipeline:finetune] complete, skipped" in capsys.readouterr().out


def test_pipeline_refuses_other_settings(tmp_path):
    Pipeline(tmp_path, load_config("default", ["env.id=minigrid:DoorKey-5x5"])).tracker.save()
    with pytest.raises(ConfigError, match="pairs"):
        Pipeline(tmp_path, load_config("default", ["env.id=minigrid:DoorKey-5x5", "annotate.pairs=7"]))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipe")
    assert main(["pipeline", "--run-dir", str(root), *FLAGS, "--finetune-steps", "0"]) == 0
    return root


def _stored_vs_scored(run_dir, model):
    """r_sem as stored, and R_psi on the same frames at the run's scale (motif.normalize, center, clip)."""
    from sensei.config.variants import reward_options

    options = reward_options(read_config(run_dir / "config.yaml"))
    stored, scored = [], []
    for path in chunks.list_chunks(run_dir):
        chunk = chunks.load_chunk(path)
        mask = chunk["frame_mask"]
        stored.append(chunk["r_sem"][mask])
        scored.append(model.score(chunk["frames/main"], chunk["vector"][mask], **options))
    return np.concatenate(stored), np.concatenate(scored)


def test_r_sem_in_the_sensei_replay_equals_r_psi_on_those_frames(finished):
    from sensei.motif import load_reward_model

    model = load_reward_model(finished / "motif")
    stored, scored = _stored_vs_scored(finished / "explore" / "sensei-s0", model)
    assert len(stored) >= 120 and stored.std() > 0
    np.testing.assert_allclose(stored, scored, rtol=1e-4, atol=1e-5)


def test_reannotate_generation_2(finished, capsys):
    from sensei.labeling.store import LabelStore
    from sensei.motif import load_reward_model

    run_dir = finished / "explore" / "sensei-s0"
    argv = ["reannotate", str(run_dir), "--steps", "40", "--pairs", "60", "--epochs", "1", "--no-progress"]
    assert main(argv) == 0
    store = LabelStore(run_dir / "annotations" / "gen2" / "labels.sqlite")
    try:
        assert store.counts()["done"] == 60
    finally:
        store.close()
    gen2 = load_reward_model(run_dir / "motif-gen2")
    sources = gen2.metadata["label_source"]["stores"]
    assert [Path(s["run_dir"]).name for s in sources] == ["collect", "sensei-s0"]
    assert RunFolder(run_dir).counters()["env_steps"] == 160
    cfg = read_config(run_dir / "config.yaml")
    assert Path(cfg.motif.checkpoint) == (run_dir / "motif-gen2").resolve()
    # Every stored step, old (relabelled) and new, carries generation 2's reward.
    stored, scored = _stored_vs_scored(run_dir, gen2)
    np.testing.assert_allclose(stored, scored, rtol=1e-4, atol=1e-5)
    done = json.loads((run_dir / "reannotate.json").read_text())["done"]
    assert done == ["annotate", "distill", "relabel", "explore"]
    capsys.readouterr()
    assert main(argv) == 0  # resumes: nothing left to do
    assert "[pipeline:reannotate" not in capsys.readouterr().out


def test_pipeline_kill_9_in_the_middle_of_a_stage_then_rerun(tmp_path):
    import subprocess
    import sys

    from kill_helpers import SUBPROCESS_ENV, kill_when_checkpointed

    root = tmp_path / "pipe"
    cmd = [sys.executable, "-m", "sensei.cli", "pipeline", "--run-dir", str(root), *FLAGS,
           "--set", "run.checkpoint_every=32", "--explore-steps", "400", "--finetune-steps", "0"]
    sensei_run = root / "explore" / "sensei-s0"
    kill_when_checkpointed(cmd, sensei_run, lambda c: c["env_steps"] >= 96)
    assert json.loads((root / "pipeline.json").read_text())["done"] == ["collect", "annotate", "distill"]
    at_kill = RunFolder(sensei_run).counters()["env_steps"]
    assert at_kill < 400
    out = subprocess.run(cmd, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert f"resumed {sensei_run} at step {at_kill}" in out.stdout
    assert "[pipeline:distill] complete, skipped" in out.stdout
    assert RunFolder(sensei_run).counters()["env_steps"] == 400
    assert (root / "report" / "report.md").exists()
