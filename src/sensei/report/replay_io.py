"""The report's reads of a run: its replay (through :mod:`sensei.data.reader` only) and what its
checkpoint counts.

Kept in one place so that a change of the replay reader touches these functions only. A report
reads only what the run's latest checkpoint counts: replay chunks and log rows written after it
(by a run still going, or one killed since) are left out, as a resumed run drops them. A folder
without a checkpoint (e.g. one written by hand) is read whole.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import numpy as np

from sensei.data import reader
from sensei.errors import SenseiError
from sensei.paths import CHECKPOINT_FILE, EPISODES_FILE, PREVIOUS_CHECKPOINT_FILE, REPLAY_DIR
from sensei.utils import read_jsonl


@functools.lru_cache(maxsize=64)
def _checkpoint(run_dir: str, stamp: tuple[int, int]) -> dict[str, Any] | None:
    from sensei.rundir import RunFolder

    try:
        state = RunFolder(run_dir).read_checkpoint(quiet=True)
    except SenseiError:
        return None
    if state is None:
        return None
    chunks = (state.get("replay") or {}).get("chunks")
    return {"counters": dict(state.get("counters") or {}), "chunks": dict(chunks) if isinstance(chunks, dict) else None,
            "config": state.get("config")}


def checkpoint_summary(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """``{"counters": {env_steps, updates, episodes}, "chunks": {stream: n} or None, "config": dict}`` of a
    run's latest readable checkpoint; None when it has none (read once per checkpoint file)."""
    run_dir = Path(run_dir)
    stamp = tuple(p.stat().st_mtime_ns if p.exists() else 0
                  for p in (run_dir / CHECKPOINT_FILE, run_dir / PREVIOUS_CHECKPOINT_FILE))
    return _checkpoint(str(run_dir), stamp) if any(stamp) else None


def counted_chunk_names(run_dir: str | os.PathLike) -> list[str]:
    """The replay chunks the checkpoint counts (see :func:`reader.chunk_names`); every chunk on disk
    when the folder has no checkpoint, or one from before chunks were counted."""
    names = reader.chunk_names(run_dir)
    summary = checkpoint_summary(run_dir)
    if summary is None or summary["chunks"] is None:
        return names
    counted = summary["chunks"]

    def kept(name: str) -> bool:
        stream, seq = Path(name).parent.name, Path(name).stem
        return seq.isdigit() and int(seq) < int(counted.get(stream, 0))

    return [name for name in names if kept(name)]


def episode_records(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The finished episodes of ``episodes.jsonl`` up to the checkpoint's env step (all without one)."""
    records = read_jsonl(Path(run_dir) / EPISODES_FILE)
    summary = checkpoint_summary(run_dir)
    if summary is None or "env_steps" not in summary["counters"]:
        return records
    last = summary["counters"]["env_steps"]
    return [r for r in records if r.get("env_steps", 0) <= last]

#: Keys of a step that open-loop predictions read (those a chunk lacks are left out).
SEQUENCE_KEYS = ("image", "cells", "vector", "action", "is_first", "r_sem")


def sequence_windows(run_dir: str | os.PathLike, count: int, length: int,
                     rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
    """Up to ``count`` windows of ``length`` consecutive steps, each inside one episode of one chunk.

    At most ``count`` chunks holding such a window are read, in a random order, and the windows
    are dealt out over them in turn, so they come from different parts of the run. Each window is
    ``{key: (length, ...)}`` over :data:`SEQUENCE_KEYS`; fewer than ``count`` come back when the
    replay holds fewer distinct windows (none while nothing has been written yet).
    """
    names = counted_chunk_names(run_dir)
    loaded: list[tuple[dict[str, np.ndarray], list[int]]] = []
    for index in rng.permutation(len(names)):
        chunk = reader.read_chunk(run_dir, names[int(index)], keys=SEQUENCE_KEYS).values
        first = chunk["is_first"].astype(bool)
        if len(first) < length:
            continue
        # A start s is valid when no episode begins inside (s, s + length).
        starts_inside = np.concatenate([[0], np.cumsum(first[1:])])
        valid = np.flatnonzero(starts_inside[length - 1:] - starts_inside[:len(first) - length + 1] == 0)
        if len(valid):
            loaded.append((chunk, list(rng.permutation(valid))))
        if len(loaded) == count:
            break
    windows: list[dict[str, np.ndarray]] = []
    while len(windows) < count and any(starts for _, starts in loaded):
        for chunk, starts in loaded:
            if starts and len(windows) < count:
                start = int(starts.pop())
                window = {key: chunk[key][start:start + length] for key in SEQUENCE_KEYS if key in chunk}
                window["is_first"] = window["is_first"].copy()
                window["is_first"][0] = True  # the world model starts fresh at the window's first step
                windows.append(window)
    return windows


def position_steps(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """The agent's cell of every stored step the checkpoint counts and that step's interactions.

    Returns ``{"x": (N,) int, "y": (N,) int, "is_first": (N,) bool, "episode": (N,) int,
    "interaction/<name>": (N,) bool}`` from the oracle keys ``agent_x`` / ``agent_y`` that the grid
    envs (MiniGrid, MiniHack) record (``is_first``: an episode's first observation, before any action).
    """
    parts: dict[str, list[np.ndarray]] = {}
    for name in counted_chunk_names(run_dir):
        steps = reader.read_chunk(run_dir, name, keys=("oracle/agent_x", "oracle/agent_y", "interaction/",
                                                       "is_first", "episode"))
        chunk = steps.values
        if "oracle/agent_x" not in chunk:
            raise SenseiError(f"{steps.refs[0].rsplit('#', 1)[0]} records no agent position (oracle/agent_x): "
                              "coverage maps need a grid env (minigrid:*, minihack:*) run with this version of sensei")
        parts.setdefault("x", []).append(chunk["oracle/agent_x"].astype(np.int64))
        parts.setdefault("y", []).append(chunk["oracle/agent_y"].astype(np.int64))
        parts.setdefault("is_first", []).append(chunk["is_first"].astype(bool))
        parts.setdefault("episode", []).append(chunk["episode"].astype(np.int64))
        for key in chunk:
            if key.startswith("interaction/"):
                parts.setdefault(key, []).append(chunk[key].astype(bool))
    if not parts:
        raise SenseiError(f"{run_dir} has no replay chunks yet (nothing under {REPLAY_DIR}/)")
    return {key: np.concatenate(values) for key, values in parts.items()}
