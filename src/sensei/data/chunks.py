"""The on-disk replay format: immutable chunk files of consecutive steps from one env stream.

Layout inside a run folder::

    replay/<stream>/<seq:06d>.npz     # numpy savez_compressed, written atomically

A *stream* is one env copy in one process lifetime (its id is unique per run); its chunks,
read in ``seq`` order and concatenated, are its steps in the order they happened. Episode
boundaries inside a stream are marked by ``is_first``. Keys of a chunk (T = steps in it):

* ``image`` uint8 (T, 64, 64, 3); ``vector`` float32 (T, D) when the env has one; ``cells`` uint8
  (T, rows, cols) with symbolic observations (``env.obs=symbolic``)
* ``action`` float32 (T, A): the policy's normalised action taken *before* this observation
  (zeros when ``is_first``): one-hot for Discrete spaces, in [-1, 1] for Box spaces
  (``sensei.envs.codec.ActionCodec`` maps it to env units)
* ``reward`` float32 (T,): task reward received on arriving at this observation
* ``is_first``, ``is_last``, ``is_terminal`` bool (T,)
* ``episode`` int64 (T,): a run-unique episode id; ``step`` int32 (T,): index in the episode
* ``oracle_score`` float32 (T,); ``oracle/<key>`` float32 (T,)
* ``interaction/<name>`` bool (T,); ``task_reward/<name>`` float32 (T,)
* ``r_sem`` float32 (T,) when a semantic reward model scored the steps
* ``frame_mask`` bool (T,): steps whose annotation frames are kept (every k-th step);
  ``frames/<name>`` uint8 (K, H, W, 3): those frames, in step order (K = frame_mask.sum())

Once written a chunk never changes, except that ``sensei relabel`` may rewrite one
atomically to add ``r_sem``. So ``(chunk path, index)`` is a stable reference to a step.
Read chunks through :mod:`sensei.data.reader`; only it and this module know the layout.
"""

from __future__ import annotations

import io
import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensei.paths import REPLAY_DIR
from sensei.utils import atomic_write_bytes


def new_stream_id(index: int) -> str:
    """A run-unique stream name for env copy ``index``."""
    return f"{uuid.uuid4().hex[:12]}-{index}"


def new_episode_id() -> int:
    """A run-unique 62-bit episode id."""
    return uuid.uuid4().int >> 66


def save_chunk(path: str | os.PathLike, data: dict[str, np.ndarray]) -> None:
    """Write one chunk atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **data)
    atomic_write_bytes(path, buf.getvalue())


def load_chunk(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read one chunk fully into memory."""
    with np.load(path, allow_pickle=False) as npz:
        return {key: npz[key] for key in npz.files}


def chunk_path(run_dir: str | os.PathLike, stream: str, seq: int) -> Path:
    """Where chunk ``seq`` of ``stream`` is written."""
    return Path(run_dir) / REPLAY_DIR / stream / f"{seq:06d}.npz"


def list_chunks(run_dir: str | os.PathLike) -> list[Path]:
    """All chunk files of a run, ordered by stream then sequence number."""
    root = Path(run_dir) / REPLAY_DIR
    if not root.exists():
        return []
    return sorted(p for p in root.glob("*/*.npz") if not p.name.startswith("."))


def streams(run_dir: str | os.PathLike) -> dict[str, list[Path]]:
    """Chunk files grouped by stream, each list in sequence order."""
    out: dict[str, list[Path]] = {}
    for path in list_chunks(run_dir):
        out.setdefault(path.parent.name, []).append(path)
    return out


@dataclass(frozen=True)
class StepRef:
    """A stable reference to one stored step: the chunk (relative to the run) and index."""

    chunk: str
    index: int

    def __str__(self) -> str:
        return f"{self.chunk}#{self.index}"

    @classmethod
    def parse(cls, text: str) -> StepRef:
        chunk, index = text.rsplit("#", 1)
        return cls(chunk, int(index))


def frame_rows(frame_mask: np.ndarray) -> np.ndarray:
    """(T,) int64: the row of ``frames/<name>`` holding each step's frame, -1 where none was kept.

    Row k of ``frames/<name>`` belongs to the k-th step whose ``frame_mask`` is set.
    """
    mask = np.asarray(frame_mask, bool)
    return np.where(mask, np.cumsum(mask) - 1, -1).astype(np.int64)


def frame_at(chunk: dict[str, np.ndarray], index: int, name: str = "main") -> np.ndarray | None:
    """The annotation frame ``name`` of step ``index`` of a loaded chunk, or None if not kept."""
    row = int(frame_rows(chunk["frame_mask"])[index])
    if row < 0 or f"frames/{name}" not in chunk:
        return None
    return chunk[f"frames/{name}"][row]
