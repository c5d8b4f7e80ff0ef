"""Shared helpers of the reliability tests: the CLI in-process, one-line error checks, simulated kills."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from sensei.cli import main
from sensei.data import chunks
from sensei.utils import read_jsonl

ENV = "minigrid:DoorKey-5x5"
# A quick random run (prefill above the steps: no training), as CLI flags and as config overrides.
QUICK = {"run.progress": "false", "env.max_steps": "30", "run.prefill": "100000", "agent.threads": "1"}
QUICK_FLAGS = ["--preset", "debug", "--env", ENV] + [a for k, v in QUICK.items() for a in ("--set", f"{k}={v}")]
TRACEBACK = "traceback"


def cli(argv: list[str], capsys) -> tuple[int | str, str, str]:
    """(exit status, stdout, stderr) of ``sensei ARGV`` in-process; an exception escaping main is
    returned as the status ``"traceback"`` with its repr appended to stderr."""
    capsys.readouterr()
    try:
        rc: int | str = main([str(a) for a in argv])
    except SystemExit as exit_:
        rc = exit_.code if isinstance(exit_.code, int) else 2
    except Exception as err:  # what a user would see as a traceback
        out = capsys.readouterr()
        return TRACEBACK, out.out, out.err + repr(err)
    out = capsys.readouterr()
    return rc, out.out, out.err


def error_line(rc, err: str, *needles: str) -> str:
    """Assert a clean failure: status 2, exactly one ``sensei: error:`` line containing ``needles``."""
    assert rc == 2, f"expected exit status 2, got {rc}: {err[-600:]}"
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("sensei: error:")]
    assert len(lines) == 1, err
    for needle in needles:
        assert needle.lower() in lines[0].lower(), f"{needle!r} not in {lines[0]!r}"
    return lines[0]


class Killed(BaseException):
    """Stands in for kill -9 at a chosen moment: nothing catches it (KeyboardInterrupt handlers do not)."""


@contextlib.contextmanager
def kill_at_checkpoint(monkeypatch, n: int):
    """The ``n``-th checkpoint a Trainer tries to write (1-based) is where the process dies."""
    from sensei.run import Trainer

    original = Trainer._save_checkpoint
    calls = {"n": 0}

    def dying(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == n:
            raise Killed
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Trainer, "_save_checkpoint", dying)
    try:
        yield
    finally:
        monkeypatch.setattr(Trainer, "_save_checkpoint", original)


def replay_steps(run_dir: Path) -> tuple[int, int]:
    """(steps that followed an action, i.e. not is_first; streams) of a run folder's replay."""
    acted = 0
    for path in chunks.list_chunks(run_dir):
        acted += int((~chunks.load_chunk(path)["is_first"]).sum())
    return acted, len(chunks.streams(run_dir))


def assert_consistent(run_dir: Path, steps: int | None = None) -> dict:
    """The run folder agrees with its checkpoint: replay, logs and counters tell one story."""
    from sensei.rundir import RunFolder

    counters = RunFolder(run_dir).counters()
    assert counters is not None, f"{run_dir} has no checkpoint"
    if steps is not None:
        assert counters["env_steps"] == steps
    acted, _ = replay_steps(run_dir)
    assert acted == counters["env_steps"], f"replay holds {acted} acted steps, checkpoint counts {counters}"
    logged = [r["env_steps"] for r in read_jsonl(run_dir / "metrics.jsonl") if "fps" in r]
    assert logged == sorted(set(logged)), f"repeated metric rows: {logged}"
    assert not logged or logged[-1] <= counters["env_steps"]
    assert len(read_jsonl(run_dir / "episodes.jsonl")) == counters["episodes"]
    assert not list(run_dir.rglob(".*.tmp"))
    return counters


def garble(path: Path, how: str) -> None:
    """Damage a file: ``truncate`` (half of it), ``garble`` (bytes in the middle), ``empty`` or ``delete``."""
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif how == "garble":
        middle = len(data) // 2
        noise = np.random.default_rng(0).integers(0, 256, min(64, max(1, len(data) // 4)), dtype=np.uint8)
        path.write_bytes(data[:middle] + noise.tobytes() + data[middle + len(noise):])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "delete":
        path.unlink()
    else:
        raise ValueError(how)
