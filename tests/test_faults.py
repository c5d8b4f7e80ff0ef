"""Fault injection: kill -9 each phase at a random moment, re-run the same command, check the folder.

A few trials per phase run in CI; ``SENSEI_FAULT_TRIALS=N`` runs N per phase (and adds the pipeline).
Every trial is seeded by its number, and its kill moment is in the assertion message.
"""

import json
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

pytest.importorskip("minigrid")

from fake_vlm_server import FakeVLMServer, ServerState, make_run  # noqa: E402
from kill_helpers import SUBPROCESS_ENV  # noqa: E402
from reliability_helpers import ENV, assert_consistent, cli  # noqa: E402
from sensei.rundir import (
    RunFolder,  # noqa: E402
    label_store_path,  # noqa: E402
)
from sensei.utils import read_jsonl  # noqa: E402

TRIALS = int(os.environ.get("SENSEI_FAULT_TRIALS", "2"))
SENSEI = [sys.executable, "-m", "sensei.cli"]


def kill_when(cmd: list[str], ready, extra: float, timeout: float = 240) -> str:
    """Start ``cmd``; once ``ready()`` holds, wait ``extra`` seconds and SIGKILL it. Returns what happened."""
    proc = subprocess.Popen([str(c) for c in cmd], env=SUBPROCESS_ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + timeout
    try:
        while time.time() < deadline and proc.poll() is None and not ready():
            time.sleep(0.05)
        time.sleep(extra)
        if proc.poll() is not None:
            return f"finished before the kill (status {proc.returncode})"
        proc.send_signal(signal.SIGKILL)
        return "killed"
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def _checkpointed(run_dir: Path, at: int):
    def ready() -> bool:
        if at == 0:
            return (run_dir / "metrics.jsonl").exists()
        counters = RunFolder(run_dir).counters() if (run_dir / "checkpoints").exists() else None
        return bool(counters) and counters["env_steps"] >= at
    return ready


TRAIN_STEPS = 96
TRAIN_ARGS = ["--preset", "debug", "--env", ENV, "--steps", TRAIN_STEPS, "--set", "run.progress=false",
              "--set", "env.max_steps=30", "--set", "run.prefill=32", "--set", "agent.train_ratio=4",
              "--set", "run.checkpoint_every=16", "--set", "replay.chunk=4", "--set", "run.log_every=8",
              "--set", "agent.threads=1"]


@pytest.mark.parametrize("trial", range(TRIALS))
@pytest.mark.parametrize("phase", ["collect", "train"])
def test_kill_a_training_phase_at_a_random_moment(tmp_path, capsys, phase, trial):
    rng = random.Random(f"{phase}-{trial}")
    at, extra = rng.choice([0, 16, 32, 48, 64]), rng.uniform(0.0, 0.8)
    run_dir = tmp_path / "run"
    argv = [phase, "--run-dir", run_dir, *TRAIN_ARGS] + (["--behavior", "p2e"] if phase == "train" else [])
    what = kill_when(SENSEI + argv, _checkpointed(run_dir, at), extra)
    rc, _, err = cli(argv, capsys)
    assert rc == 0, f"after a kill at checkpoint {at} + {extra:.2f} s ({what}): {err[-800:]}"
    counters = assert_consistent(run_dir, TRAIN_STEPS)
    assert counters["updates"] == (TRAIN_STEPS - 32) * 4 // (4 * 16)


@pytest.mark.parametrize("trial", range(TRIALS))
def test_kill_annotate_at_a_random_moment(tmp_path, capsys, trial):
    rng = random.Random(f"annotate-{trial}")
    pairs, at = 40, rng.randrange(0, 30)
    make_run(tmp_path, episodes=4)
    server = FakeVLMServer(ServerState(latency=0.02)).start()
    try:
        argv = ["annotate", tmp_path, "--base-url", server.base_url, "--model", "m", "--prompt", "robodesk",
                "--pairs", pairs, "--concurrency", 2, "--no-progress", "--env", ENV]

        def labelled() -> bool:
            try:
                # read-only: a plain connect would create an empty store file before the job does
                with sqlite3.connect(f"{label_store_path(tmp_path, 'openai').as_uri()}?mode=ro", uri=True) as db:
                    return db.execute("SELECT COUNT(*) FROM pairs WHERE status != 'pending'").fetchone()[0] >= at
            except sqlite3.Error:
                return False

        what = kill_when(SENSEI + argv, labelled, rng.uniform(0.0, 0.3))
        rc, _, err = cli(argv, capsys)
        assert rc == 0, f"after a kill at {at} labels ({what}): {err[-800:]}"
        db = sqlite3.connect(label_store_path(tmp_path, "openai"))
        statuses = Counter(s for (s,) in db.execute("SELECT status FROM pairs"))
        requests = Counter(p for (p,) in db.execute("SELECT pair_id FROM requests WHERE error IS NULL"))
        db.close()
        assert sum(statuses.values()) == pairs and statuses["pending"] == 0, statuses
        assert max(requests.values()) == 1  # no pair was labelled twice
        answered = Counter(server.state.answered_keys())
        assert sum(n - 1 for n in answered.values()) <= 2  # paid twice: at most the 2 requests in flight
    finally:
        server.stop()


@pytest.fixture(scope="module")
def labelled_run(tmp_path_factory):
    from sensei.cli import main

    run_dir = tmp_path_factory.mktemp("labelled") / "run"
    make_run(run_dir, episodes=6)
    assert main(["annotate", str(run_dir), "--annotator", "oracle", "--pairs", "200", "--no-progress",
                 "--env", ENV]) == 0
    return run_dir


@pytest.mark.parametrize("trial", range(TRIALS))
def test_kill_distill_at_a_random_moment(labelled_run, tmp_path, capsys, trial):
    import shutil

    from sensei.motif import load_reward_model

    rng = random.Random(f"distill-{trial}")
    epochs, at = 6, rng.randrange(0, 5)
    run_dir = tmp_path / "run"
    shutil.copytree(labelled_run, run_dir)
    argv = ["distill", run_dir, "--epochs", epochs, "--no-progress", "--set", "distill.batch_size=8"]
    metrics = run_dir / "motif" / "metrics.jsonl"
    what = kill_when(SENSEI + argv, lambda: len(read_jsonl(metrics)) >= at and metrics.exists(),
                     rng.uniform(0.0, 0.5))
    rc, _, err = cli(argv, capsys)
    assert rc == 0, f"after a kill at epoch {at} ({what}): {err[-800:]}"
    assert [r["epoch"] for r in read_jsonl(metrics)] == list(range(epochs))
    model = load_reward_model(run_dir / "motif")
    assert model.metadata["epoch"] == min(range(epochs), key=lambda e: read_jsonl(metrics)[e]["val_loss"])
    assert not list(run_dir.rglob(".*.tmp"))


@pytest.mark.skipif("SENSEI_FAULT_TRIALS" not in os.environ, reason="long; set SENSEI_FAULT_TRIALS to run")
@pytest.mark.parametrize("trial", range(TRIALS))
def test_kill_the_pipeline_at_a_random_moment(tmp_path, capsys, trial):
    rng = random.Random(f"pipeline-{trial}")
    root = tmp_path / "pipe"
    argv = ["pipeline", "--run-dir", root, "--env", ENV, "--preset", "debug", "--set", "env.max_steps=40",
            "--set", "run.prefill=48", "--set", "agent.train_ratio=8", "--collect-steps", 160, "--pairs", 100,
            "--distill-epochs", 2, "--explore-steps", 96, "--finetune-steps", 0, "--no-progress",
            "--set", "run.checkpoint_every=32", "--set", "agent.threads=1"]
    delay = rng.uniform(4.0, 14.0)  # the run takes about 10-20 s here
    start = time.time()
    what = kill_when(SENSEI + argv, lambda: time.time() - start > delay, 0.0, timeout=600)
    rc, _, err = cli(argv, capsys)
    assert rc == 0, f"after a kill at {delay:.1f} s ({what}): {err[-800:]}"
    assert json.loads((root / "pipeline.json").read_text())["done"][-1] == "report"
    assert_consistent(root / "collect", 160)
    for method in ("sensei", "p2e"):
        assert_consistent(root / "explore" / f"{method}-s0", 96)
