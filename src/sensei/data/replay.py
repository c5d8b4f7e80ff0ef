"""The replay: steps kept in memory for sampling training sequences and written to disk in chunks.

Each env copy feeds one *stream*. A stream's training keys live in growable numpy arrays so a
sequence of ``T`` steps is one slice; everything a step carries (annotation frames,
interactions, oracle state) is buffered and written as an immutable chunk file every
``cfg.chunk`` steps and on :meth:`Replay.flush` (called before every checkpoint). On start
the chunks already on disk are loaded back, so a resumed run samples from all its data.

The checkpoint is the truth: :meth:`Replay.state` records the chunks each stream has written, and
:func:`prune` (called before a resumed run opens its replay) deletes the chunk files written after
that checkpoint, so a kill between a chunk and the next checkpoint leaves no steps it does not count.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sensei.config import ReplayConfig
from sensei.data import chunks
from sensei.data.reader import read_chunk_file
from sensei.errors import SenseiError

#: Keys kept in memory and returned by :meth:`Replay.sample`.
TRAIN_KEYS = ("image", "cells", "vector", "action", "reward", "is_first", "is_terminal", "r_sem")


class _Stream:
    """Growable per-key arrays for one stream's training keys."""

    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}
        self.start = 0  # steps before ``start`` were evicted (capacity)
        self.size = 0
        self._events: list[np.ndarray] = []  # indices of steps whose ``vector`` differs from the step before

    def events(self) -> np.ndarray:
        """Indices (into ``arrays``) of the kept steps where the ``vector`` observation changed within an episode
        (e.g. a key picked up): what ``replay.event_frac`` samples around."""
        if not self._events:
            return np.zeros(0, np.int64)
        if len(self._events) > 1:
            self._events = [np.concatenate(self._events)]
        found = self._events[0]
        return found[found >= self.start]

    def _find_events(self, begin: int, n: int) -> None:
        if "vector" not in self.arrays or begin + n < 2:
            return
        lo = max(begin, 1)
        vector, first = self.arrays["vector"], self.arrays["is_first"]
        changed = np.any(vector[lo: begin + n] != vector[lo - 1: begin + n - 1], axis=tuple(range(1, vector.ndim)))
        changed &= ~first[lo: begin + n].astype(bool)
        if changed.any():
            self._events.append(lo + np.flatnonzero(changed))

    def extend(self, data: dict[str, np.ndarray]) -> None:
        n = len(data["is_first"])
        if not self.arrays:
            cap = max(1024, n)
            self.arrays = {k: np.empty((cap, *v.shape[1:]), v.dtype) for k, v in data.items()}
        if set(data) != set(self.arrays):
            raise ValueError(f"step keys changed within a stream: {sorted(data)} vs {sorted(self.arrays)}")
        if self.size + n > len(self.arrays["is_first"]):
            cap = max(2 * len(self.arrays["is_first"]), self.size + n)
            for k, v in self.arrays.items():
                grown = np.empty((cap, *v.shape[1:]), v.dtype)
                grown[: self.size] = v[: self.size]
                self.arrays[k] = grown
        for k, v in data.items():
            self.arrays[k][self.size: self.size + n] = v
        self._find_events(self.size, n)
        self.size += n

    def __len__(self) -> int:
        return self.size - self.start


class Replay:
    """In-memory sampling view plus the on-disk chunk store of a run folder."""

    def __init__(self, run_dir: str | os.PathLike, cfg: ReplayConfig, seed: int = 0,
                 task: str = "reward", sources: tuple[str | os.PathLike, ...] = ()):
        """``task``: the reward the batches carry as ``reward`` ("reward" = the env reward, else
        the chunks' ``task_reward/<task>``); ``sources``: other run folders whose replay is
        loaded read-only (finetuning reuses the explored replay)."""
        self.run_dir = Path(run_dir)
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.task = task
        self.reward_key = "reward" if task == "reward" else f"task_reward/{task}"
        self._streams: dict[str, _Stream] = {}
        self._pending: dict[str, list[dict[str, Any]]] = {}
        self._next_seq: dict[str, int] = {}
        for source in sources:
            self._load(Path(source), prefix=f"{Path(source).name}:")
        self._load(self.run_dir)

    # ---- loading -------------------------------------------------------------------------
    def _load(self, run_dir: Path, prefix: str = "") -> None:
        for stream, paths in chunks.streams(run_dir).items():
            for path in paths:
                data = read_chunk_file(path, keys=(*TRAIN_KEYS, "task_reward/"))
                self._stream(prefix + stream).extend(self._train_arrays(data, path))
            if not prefix:
                self._next_seq[stream] = int(paths[-1].stem) + 1
        self._evict()

    def _train_arrays(self, data: dict[str, np.ndarray], where: object) -> dict[str, np.ndarray]:
        if self.reward_key not in data:
            tasks = sorted(k.split("/", 1)[1] for k in data if k.startswith("task_reward/"))
            raise SenseiError(f"{where} has no {self.reward_key!r}; its tasks are: {', '.join(tasks) or 'none'}")
        out = {k: data[k] for k in TRAIN_KEYS if k in data and k != "reward"}
        out["reward"] = data[self.reward_key].astype(np.float32)
        return out

    def _stream(self, name: str) -> _Stream:
        if name not in self._streams:
            self._streams[name] = _Stream()
        return self._streams[name]

    # ---- adding --------------------------------------------------------------------------
    def add(self, stream: str, step: dict[str, Any]) -> None:
        """Append one step (see chunks.py for the keys) to ``stream``."""
        pending = self._pending.setdefault(stream, [])
        step = dict(step)
        step["frame_mask"] = bool(int(step["step"]) % self.cfg.frame_every == 0)
        pending.append(step)
        arrays = {k: np.asarray(step[k])[None] for k in TRAIN_KEYS if k in step and k != "reward"}
        reward = step["reward"] if self.reward_key == "reward" else step["task_rewards"][self.task]
        arrays["reward"] = np.asarray(reward, np.float32)[None]
        self._stream(stream).extend(arrays)
        self._evict()
        if len(pending) >= self.cfg.chunk:
            self._write(stream)

    def flush(self) -> None:
        """Write every partly filled chunk to disk (before a checkpoint)."""
        for stream in list(self._pending):
            if self._pending[stream]:
                self._write(stream)

    def _write(self, stream: str) -> None:
        steps = self._pending[stream]
        seq = self._next_seq.get(stream, 0)
        chunks.save_chunk(chunks.chunk_path(self.run_dir, stream, seq), _collate(steps))
        self._next_seq[stream] = seq + 1
        self._pending[stream] = []

    def _evict(self) -> None:
        if self.cfg.capacity is None:
            return
        excess = len(self) - self.cfg.capacity
        for stream in self._streams.values():
            if excess <= 0:
                break
            drop = min(excess, len(stream))
            stream.start += drop
            excess -= drop

    # ---- sampling ------------------------------------------------------------------------
    def __len__(self) -> int:
        return sum(len(s) for s in self._streams.values())

    def can_sample(self, length: int) -> bool:
        """True once some stream holds at least ``length`` steps."""
        return any(len(s) >= length for s in self._streams.values())

    def sample(self, batch_size: int, length: int) -> dict[str, np.ndarray]:
        """``batch_size`` sequences of ``length`` consecutive steps, uniformly over start steps; with
        ``replay.event_frac`` > 0 that share of them holds a step where ``vector`` changed (an event drawn
        uniformly, at a uniform place after the sequence's first step, or in its last ``replay.event_last``
        steps, or up to ``replay.event_ahead`` steps after its end), while there are such events."""
        streams = [s for s in self._streams.values() if len(s) >= length]
        if not streams:
            raise ValueError(f"no stream holds {length} steps yet ({len(self)} steps stored)")
        starts_per_stream = np.array([len(s) - length + 1 for s in streams], dtype=np.float64)
        which = self.rng.choice(len(streams), size=batch_size, p=starts_per_stream / starts_per_stream.sum())
        # Keys every stream has: a finetune run's own steps carry no r_sem while the reused
        # SENSEI replay does, and the task behaviour needs none.
        keys = set.intersection(*(set(s.arrays) for s in streams))
        batch = {k: [] for k in keys}
        starts = [streams[idx].start + int(self.rng.integers(0, len(streams[idx]) - length + 1)) for idx in which]
        picked = [streams[idx] for idx in which]
        if self.cfg.event_frac > 0:
            self._event_starts(streams, picked, starts, length)
        for stream, start in zip(picked, starts):
            for k in keys:
                batch[k].append(stream.arrays[k][start: start + length])
        out = {k: np.stack(v) for k, v in batch.items()}
        # A sequence's first step starts fresh: the world model has no state from before it.
        out["is_first"][:, 0] = True
        return out

    def _event_starts(self, streams: list[_Stream], picked: list[_Stream], starts: list[int], length: int) -> None:
        """Replace the first ``round(event_frac * batch)`` uniform sequences by ones around an event (in place)."""
        events = [(stream, stream.events()) for stream in streams]
        counts = np.array([len(e) for _, e in events], dtype=np.float64)
        hot = min(int(round(self.cfg.event_frac * len(starts))), len(starts))
        if not counts.sum() or not hot or length < 2:
            return
        for i in range(hot):
            stream, found = events[int(self.rng.choice(len(events), p=counts / counts.sum()))]
            event = int(found[self.rng.integers(0, len(found))])
            # the event's place in the sequence: never its (fresh) first step; with event_last, in its last steps;
            # with event_ahead, up to that many steps after the sequence's end (places length .. length + K - 1)
            low = max(1, length - self.cfg.event_last) if self.cfg.event_last else 1
            at = int(self.rng.integers(low, length + self.cfg.event_ahead))
            picked[i] = stream
            starts[i] = min(max(event - at, stream.start), stream.size - length)

    def state(self) -> dict[str, Any]:
        """Sampling RNG state and the number of chunks each own stream has written, for checkpoints
        (call :meth:`flush` first so that every stored step is in a counted chunk)."""
        return {"rng": self.rng.bit_generator.state, "chunks": dict(self._next_seq)}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned."""
        self.rng.bit_generator.state = state["rng"]


def prune(run_dir: str | os.PathLike, counted: dict[str, int] | None) -> tuple[list[Path], int]:
    """Delete the chunk files of ``run_dir`` that a checkpoint does not count; returns (deleted, missing).

    ``counted``: stream -> chunks written, from :meth:`Replay.state` (None: no checkpoint, so every
    chunk goes). ``missing``: counted chunks no longer on disk (moved aside by ``sensei doctor --fix``).
    """
    deleted = []
    present: dict[str, set[int]] = {}
    for stream, paths in chunks.streams(run_dir).items():
        for path in paths:
            seq = int(path.stem)
            if counted is None or seq >= counted.get(stream, 0):
                path.unlink()
                deleted.append(path)
            else:
                present.setdefault(stream, set()).add(seq)
    missing = sum(n - len(present.get(stream, ())) for stream, n in (counted or {}).items())
    for folder in {path.parent for path in deleted}:
        if not any(folder.iterdir()):
            folder.rmdir()
    return deleted, missing


def _collate(steps: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Per-step dicts -> the arrays of one chunk (see chunks.py)."""
    out: dict[str, np.ndarray] = {}
    mask = np.array([s["frame_mask"] for s in steps], dtype=bool)
    out["frame_mask"] = mask
    for key in steps[0]:
        if key in ("frame_mask", "frames", "interactions", "oracle", "task_rewards"):
            continue
        out[key] = np.stack([np.asarray(s[key]) for s in steps])
    for group, prefix, dtype in (("interactions", "interaction/", bool), ("oracle", "oracle/", np.float32),
                                 ("task_rewards", "task_reward/", np.float32)):
        names = steps[0].get(group, {}).keys()
        missing = False if dtype is bool else np.nan
        for name in names:
            out[prefix + name] = np.array([s[group].get(name, missing) for s in steps], dtype=dtype)
    kept = [s for s, m in zip(steps, mask) if m]
    for name in steps[0].get("frames", {}):
        if kept:
            out["frames/" + name] = np.stack([s["frames"][name] for s in kept])
        else:
            shape = steps[0]["frames"][name].shape
            out["frames/" + name] = np.zeros((0, *shape), np.uint8)
    return out

