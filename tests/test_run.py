"""The training loop end to end at debug size: storage, learning signal, kill -9 and resume."""

import subprocess
import sys

import numpy as np
import pytest
import torch

pytest.importorskip("minigrid")

from kill_helpers import SUBPROCESS_ENV, kill_when_checkpointed  # noqa: E402
from sensei.config import load_config  # noqa: E402
from sensei.data import chunks  # noqa: E402
from sensei.run import TrainingRun  # noqa: E402
from sensei.rundir import RunFolder  # noqa: E402
from sensei.utils import read_jsonl  # noqa: E402

ENV = "minigrid:DoorKey-5x5"


def _cfg(steps, *extra):
    return load_config("debug", [f"env.id={ENV}", f"run.steps={steps}", "run.progress=false",
                                 "behavior.name=p2e", "env.max_steps=60", *extra])


def test_p2e_debug_run_learns_and_stores_the_dataset(tmp_path):
    cfg = _cfg(400, "run.prefill=80", "run.log_every=80", "agent.train_ratio=16", "env.num_envs=2",
               "run.eval_every=200", "run.eval_episodes=1")
    counters = TrainingRun(cfg, tmp_path).run()
    assert counters["env_steps"] == 400
    assert counters["updates"] == int((400 - 80) * 16 / (4 * 16))

    logs = [r for r in read_jsonl(tmp_path / "metrics.jsonl") if "train/wm/loss" in r]
    losses = [r["train/wm/loss"] for r in logs]
    assert len(losses) >= 3 and all(np.isfinite(losses))
    assert losses[-1] < losses[0]

    data = [chunks.load_chunk(p) for p in chunks.list_chunks(tmp_path)]
    steps = sum(len(d["is_first"]) for d in data)
    assert steps >= 400 + 2  # every env step plus the reset observations
    for d in data:
        assert d["frames/main"].shape[0] == d["frame_mask"].sum() > 0
        assert d["frames/main"].std() > 0
        assert {"interaction/picked_up", "interaction/goal_reached"} <= set(d)
        assert d["action"].shape[1] == 6 or d["action"].shape[1] == 7
        assert np.all(d["action"][d["is_first"]] == 0)
    assert (tmp_path / "config.yaml").exists() and (tmp_path / "tb").is_dir()
    assert len(read_jsonl(tmp_path / "episodes.jsonl")) >= 1
    evals = [r for r in read_jsonl(tmp_path / "metrics.jsonl") if "eval/return" in r]
    assert [r["env_steps"] for r in evals] == [200, 400]
    assert all(0 < r["eval/length"] <= 60 for r in evals)


def test_resume_refuses_a_different_config(tmp_path):
    TrainingRun(_cfg(80, "run.prefill=80"), tmp_path).run()
    from sensei.errors import ConfigError

    with pytest.raises(ConfigError, match="agent.deter"):
        TrainingRun(_cfg(80, "run.prefill=80", "agent.deter=32"), tmp_path)


def _train_cmd(run_dir, steps):
    return [sys.executable, "-m", "sensei.cli", "train", "--preset", "debug", "--env", ENV,
            "--behavior", "p2e", "--steps", str(steps), "--run-dir", str(run_dir),
            "--set", "run.checkpoint_every=64", "--set", "run.prefill=64", "--set", "run.progress=false",
            "--set", "run.log_every=48",
            "--set", "agent.threads=1", "--set", "agent.train_ratio=16", "--set", "env.max_steps=60"]


def test_kill_9_then_rerun_resumes_from_the_last_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    at_kill = kill_when_checkpointed(_train_cmd(run_dir, 100_000), run_dir,
                                     lambda c: c["env_steps"] >= 128 and c["updates"] > 0)
    for path in chunks.list_chunks(run_dir):
        chunks.load_chunk(path)  # no corrupt file

    target = at_kill["env_steps"] + 64
    out = subprocess.run(_train_cmd(run_dir, target), env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"resumed {run_dir} at step {at_kill['env_steps']} ({at_kill['updates']} updates" in out.stdout
    final = RunFolder(run_dir).counters()
    assert final["env_steps"] == target
    assert final["updates"] == int((target - 64) * 16 / (4 * 16))
    assert not list(run_dir.rglob(".*.tmp"))
    logged = [r["env_steps"] for r in read_jsonl(run_dir / "metrics.jsonl")]
    assert logged == sorted(set(logged)) and logged[-1] == target  # one timeline, no repeats
    state = torch.load(run_dir / "checkpoints" / "latest.pt", weights_only=False)
    assert state["counters"] == final


def test_the_loops_evaluation_takes_the_mode_or_samples_as_run_eval_actions_says(tmp_path, monkeypatch):
    import sensei.run as run_module

    seen, real = [], run_module.evaluate_policy

    def spy(*args, **kwargs):
        seen.append(kwargs["deterministic"])
        return real(*args, **kwargs)

    monkeypatch.setattr(run_module, "evaluate_policy", spy)
    for actions in ("mode", "sample"):  # random prefill covers the run: nothing trains, the eval still runs
        TrainingRun(_cfg(40, "run.prefill=1000", "run.eval_every=40", f"run.eval_actions={actions}"),
                    tmp_path / actions).run()
    assert seen == [True, False]
