"""The report's two reads of a run's replay (through :mod:`sensei.data.chunks` only).

Kept in one place so that a change of the replay reader touches these two functions only.
"""

from __future__ import annotations

import os

import numpy as np

from sensei.data import chunks
from sensei.errors import SenseiError

#: Keys of a step that open-loop predictions read (those a chunk lacks are left out).
SEQUENCE_KEYS = ("image", "vector", "action", "is_first", "r_sem")


def sequence_windows(run_dir: str | os.PathLike, count: int, length: int,
                     rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
    """Up to ``count`` windows of ``length`` consecutive steps, each inside one episode of one chunk.

    At most ``count`` chunks holding such a window are read, in a random order, and the windows
    are dealt out over them in turn, so they come from different parts of the run. Each window is
    ``{key: (length, ...)}`` over :data:`SEQUENCE_KEYS`; fewer than ``count`` come back when the
    replay holds fewer distinct windows (none while nothing has been written yet).
    """
    paths = chunks.list_chunks(run_dir)
    loaded: list[tuple[dict[str, np.ndarray], list[int]]] = []
    for index in rng.permutation(len(paths)):
        chunk = chunks.load_chunk(paths[int(index)])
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
    """The agent's cell of every stored step and that step's interactions, over the whole replay.

    Returns ``{"x": (N,) int, "y": (N,) int, "interaction/<name>": (N,) bool}`` from the
    oracle keys ``agent_x`` / ``agent_y`` that the grid envs (MiniGrid, MiniHack) record.
    """
    parts: dict[str, list[np.ndarray]] = {}
    for path in chunks.list_chunks(run_dir):
        chunk = chunks.load_chunk(path)
        if "oracle/agent_x" not in chunk:
            raise SenseiError(f"{path} records no agent position (oracle/agent_x): coverage maps need a grid env "
                              "(minigrid:*, minihack:*) run with this version of sensei")
        parts.setdefault("x", []).append(chunk["oracle/agent_x"].astype(np.int64))
        parts.setdefault("y", []).append(chunk["oracle/agent_y"].astype(np.int64))
        for key in chunk:
            if key.startswith("interaction/"):
                parts.setdefault(key, []).append(chunk[key].astype(bool))
    if not parts:
        raise SenseiError(f"{run_dir} has no replay chunks yet (nothing under {chunks.REPLAY_DIR}/)")
    return {key: np.concatenate(values) for key, values in parts.items()}
