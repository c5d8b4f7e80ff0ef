"""The report's two reads of a run's replay (through :mod:`sensei.data.reader` only).

Kept in one place so that a change of the replay reader touches these two functions only.
"""

from __future__ import annotations

import os

import numpy as np

from sensei.data import reader
from sensei.paths import REPLAY_DIR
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
    names = reader.chunk_names(run_dir)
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
    """The agent's cell of every stored step and that step's interactions, over the whole replay.

    Returns ``{"x": (N,) int, "y": (N,) int, "interaction/<name>": (N,) bool}`` from the
    oracle keys ``agent_x`` / ``agent_y`` that the grid envs (MiniGrid, MiniHack) record.
    """
    parts: dict[str, list[np.ndarray]] = {}
    for steps in reader.iter_chunks(run_dir, keys=("oracle/agent_x", "oracle/agent_y", "interaction/")):
        chunk = steps.values
        if "oracle/agent_x" not in chunk:
            raise SenseiError(f"{steps.refs[0].rsplit('#', 1)[0]} records no agent position (oracle/agent_x): coverage maps need a grid env "
                              "(minigrid:*, minihack:*) run with this version of sensei")
        parts.setdefault("x", []).append(chunk["oracle/agent_x"].astype(np.int64))
        parts.setdefault("y", []).append(chunk["oracle/agent_y"].astype(np.int64))
        for key in chunk:
            if key.startswith("interaction/"):
                parts.setdefault(key, []).append(chunk[key].astype(bool))
    if not parts:
        raise SenseiError(f"{run_dir} has no replay chunks yet (nothing under {REPLAY_DIR}/)")
    return {key: np.concatenate(values) for key, values in parts.items()}
