"""Start a sensei command in a subprocess and kill -9 it once its run has checkpointed far enough."""

import os
import signal
import subprocess
import time

import pytest

from sensei import paths
from sensei.rundir import RunFolder

SUBPROCESS_ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def kill_when_checkpointed(cmd, run_dir, ready, timeout: float = 240) -> dict:
    """Run ``cmd``; SIGKILL it once ``ready(counters)`` holds for ``run_dir``'s checkpoint; return the counters."""
    proc = subprocess.Popen(cmd, env=SUBPROCESS_ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + timeout
    try:
        while time.time() < deadline:
            counters = RunFolder(run_dir).counters() if (run_dir / paths.CHECKPOINT_FILE).exists() else None
            if counters and ready(counters):
                break
            time.sleep(0.3)
        else:
            pytest.fail(f"{run_dir} did not checkpoint far enough within {timeout} s")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return RunFolder(run_dir).counters()
