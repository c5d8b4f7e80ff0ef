"""Reading a run's replay back: steps by reference, whole chunks and whole episodes.

This module and :mod:`sensei.data.chunks` are the only code that knows the chunk file layout
(see chunks.py); annotation, distillation, relabelling and plotting read the replay here.

* ``keys`` chooses the per-step arrays to read (``None``: all of them). A name ending in ``/``
  selects every key with that prefix, e.g. ``"interaction/"``. Keys a chunk lacks are left out.
* ``views`` chooses the annotation frames. A frame exists only for steps whose frame was kept
  (``replay.frame_every``); elsewhere a block's frame list holds ``None``.

Only the chosen keys are decompressed, so reading frames never decodes the 64x64 agent images.
A :class:`StepData` holds copies (keeping it does not keep its chunk in memory); a
:class:`Steps` block (a chunk or an episode) holds views of the chunks it was read from.

Public functions: :func:`read_steps` / :func:`try_read_steps` (and :class:`ReplayReader`, which
caches chunks between calls), :func:`chunk_names`, :func:`read_chunk`, :func:`iter_chunks`,
:func:`episode_ids`, :func:`iter_episodes`, :func:`load_episode` and :func:`add_step_key`.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensei.data.chunks import StepRef, frame_rows, list_chunks, save_chunk
from sensei.errors import SenseiError
from sensei.paths import QUARANTINE_DIR, REPLAY_DIR

Keys = tuple[str, ...] | None


class StepReadError(SenseiError):
    """A step reference that cannot be read (bad reference, missing or torn chunk, frame not kept)."""


@dataclass
class StepData:
    """One stored step: the chosen per-step values and the annotation frames of every chosen view."""

    ref: str
    values: dict[str, np.ndarray]  # key -> this step's value
    frames: dict[str, np.ndarray]  # view -> (H, W, 3) uint8

    @property
    def oracle_score(self) -> float:
        """The privileged oracle score, NaN when the chunk has none (or it was not read)."""
        return float(self.values["oracle_score"]) if "oracle_score" in self.values else float("nan")

    @property
    def vector(self) -> np.ndarray | None:
        """The observation vector, None when the env has none (or it was not read)."""
        return self.values.get("vector")


@dataclass
class Steps:
    """Consecutive stored steps (one chunk, or one episode in step order)."""

    refs: list[str]  # (T,) StepRef strings
    values: dict[str, np.ndarray]  # key -> (T, ...)
    frames: dict[str, list[np.ndarray | None]]  # view -> T frames (H, W, 3), None where not kept

    def __len__(self) -> int:
        return len(self.refs)

    def kept(self, view: str) -> np.ndarray:
        """(T,) bool: the steps whose ``view`` frame was kept."""
        return np.array([frame is not None for frame in self.frames.get(view, [None] * len(self))], bool)


@dataclass
class Episode(Steps):
    """The stored steps of one episode, in step order."""

    episode_id: int = 0


def _wanted(names: Iterable[str], keys: Keys, views: tuple[str, ...]) -> list[str]:
    """The file keys of a chunk to decompress for ``keys`` and ``views``."""
    names = list(names)
    frames = {f"frames/{v}" for v in views}
    if keys is None:
        chosen = [n for n in names if not n.startswith("frames/")]
    else:
        chosen = [n for n in names if any(n == k or (k.endswith("/") and n.startswith(k)) for k in keys)]
    return [n for n in names if n in chosen or n in frames or n == "frame_mask"]


#: What reading a torn, garbled or empty chunk file raises.
CHUNK_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def _load(path: Path, keys: Keys, views: tuple[str, ...], whole: bool = False) -> dict[str, np.ndarray]:
    """The chosen arrays of one chunk file (``whole``: every array); StepReadError when it is missing
    or unreadable."""
    if not path.exists():
        raise StepReadError(f"replay chunk {path} is missing: was the run folder moved or pruned?")
    try:
        with np.load(path, allow_pickle=False) as npz:
            names = npz.files if whole else _wanted(npz.files, keys, views)
            return {name: npz[name] for name in names}
    except CHUNK_ERRORS as err:
        raise unreadable_chunk(path, err) from err


def unreadable_chunk(path: Path, err: BaseException) -> StepReadError:
    """The error for a chunk file that cannot be read, naming the fix."""
    run_dir = path.parents[2] if len(path.parents) > 2 and path.parent.parent.name == REPLAY_DIR else None
    fix = (f"`sensei doctor {run_dir} --fix` moves it to {run_dir / QUARANTINE_DIR}/ so the rest can be used"
           if run_dir is not None else "delete or replace it")
    return StepReadError(f"replay chunk {path} is unreadable ({type(err).__name__}: {str(err)[:120]})", fix=fix)


def _length(chunk: dict[str, np.ndarray]) -> int:
    if "frame_mask" in chunk:
        return len(chunk["frame_mask"])
    return len(next(iter(chunk.values()))) if chunk else 0


def _block(name: str, chunk: dict[str, np.ndarray], views: tuple[str, ...]) -> Steps:
    """A loaded chunk as a :class:`Steps` block."""
    rows = frame_rows(chunk["frame_mask"]) if "frame_mask" in chunk else np.full(_length(chunk), -1)
    frames: dict[str, list[np.ndarray | None]] = {}
    for view in views:
        stored = chunk.get(f"frames/{view}")
        frames[view] = [None if stored is None or row < 0 else stored[row] for row in rows]
    values = {k: v for k, v in chunk.items() if k != "frame_mask" and not k.startswith("frames/")}
    return Steps([str(StepRef(name, t)) for t in range(len(rows))], values, frames)


class ReplayReader:
    """Reads steps by reference, keeping the last ``cache_chunks`` chunks decoded."""

    def __init__(self, run_dir: str | os.PathLike, keys: Keys = None, views: tuple[str, ...] = (),
                 cache_chunks: int = 32):
        self.run_dir = Path(run_dir)
        self.keys = keys
        self.views = tuple(views)
        self.cache_chunks = cache_chunks
        self._chunks: OrderedDict[str, tuple[dict[str, np.ndarray], np.ndarray]] = OrderedDict()

    def step(self, ref: str) -> StepData:
        """The step ``ref`` names, with a frame of every view; StepReadError when it cannot be read."""
        try:
            step = StepRef.parse(str(ref))
        except (ValueError, AttributeError):
            raise StepReadError(f"bad step reference {ref!r} (expected CHUNK#INDEX)") from None
        chunk, rows = self._chunk(step.chunk)
        if not 0 <= step.index < len(rows):
            raise StepReadError(f"{ref} is out of range (the chunk has {len(rows)} steps)")
        frames = {}
        if self.views:
            row = int(rows[step.index])
            for view in self.views:
                if f"frames/{view}" not in chunk:
                    stored = sorted(k.split("/", 1)[1] for k in chunk if k.startswith("frames/"))
                    raise StepReadError(f"{ref}: no annotation frame {view!r} (the chunk has {stored})")
                if row < 0:
                    raise StepReadError(f"{ref}: this step's annotation frames were not kept")
                frames[view] = chunk[f"frames/{view}"][row].copy()
        values = {k: v[step.index].copy() for k, v in chunk.items()
                  if k != "frame_mask" and not k.startswith("frames/")}
        return StepData(str(ref), values, frames)

    def steps(self, refs: Iterable[str]) -> dict[str, StepData]:
        """Several steps, each chunk read once; the first unreadable one raises StepReadError."""
        return {ref: self.step(ref) for ref in _by_chunk(refs)}

    def try_steps(self, refs: Iterable[str]) -> dict[str, StepData | str]:
        """Like :meth:`steps`, but an unreadable step maps to the reason it cannot be read."""
        out: dict[str, StepData | str] = {}
        for ref in _by_chunk(refs):
            try:
                out[ref] = self.step(ref)
            except StepReadError as err:
                out[ref] = str(err)
        return out

    def _chunk(self, name: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """A chunk's chosen arrays and its frame rows (see :func:`frame_rows`), cached."""
        if name in self._chunks:
            self._chunks.move_to_end(name)
            return self._chunks[name]
        chunk = _load(self.run_dir / name, self.keys, self.views)
        rows = frame_rows(chunk["frame_mask"]) if "frame_mask" in chunk else np.full(_length(chunk), -1)
        self._chunks[name] = (chunk, rows)
        if len(self._chunks) > self.cache_chunks:
            self._chunks.popitem(last=False)
        return chunk, rows


def _by_chunk(refs: Iterable[str]) -> list[str]:
    """Distinct refs ordered so that the refs of one chunk are consecutive (bad refs last)."""
    def key(ref: str) -> tuple[int, str, int]:
        try:
            step = StepRef.parse(str(ref))
        except (ValueError, AttributeError):
            return (1, str(ref), 0)
        return (0, step.chunk, step.index)

    return sorted(set(refs), key=key)


def read_steps(run_dir: str | os.PathLike, refs: Iterable[str], keys: Keys = None,
               views: tuple[str, ...] = ()) -> dict[str, StepData]:
    """The steps ``refs`` name (a frame of every view each), reading each chunk once."""
    return ReplayReader(run_dir, keys, views, cache_chunks=1).steps(refs)


def try_read_steps(run_dir: str | os.PathLike, refs: Iterable[str], keys: Keys = None,
                   views: tuple[str, ...] = ()) -> dict[str, StepData | str]:
    """Like :func:`read_steps`, but a step that cannot be read maps to the reason why."""
    return ReplayReader(run_dir, keys, views, cache_chunks=1).try_steps(refs)


def read_chunk_file(path: str | os.PathLike, keys: Keys = None, views: tuple[str, ...] = (),
                    whole: bool = False) -> dict[str, np.ndarray]:
    """The chosen arrays of the chunk file at ``path`` (see the module docstring for ``keys``/``views``;
    ``whole``: every array, the frames of every view included)."""
    return _load(Path(path), keys, views, whole=whole)


def chunk_names(run_dir: str | os.PathLike) -> list[str]:
    """The chunks of a run as paths relative to it (the CHUNK part of a step reference), in order."""
    run_dir = Path(run_dir)
    return [str(path.relative_to(run_dir)) for path in list_chunks(run_dir)]


def read_chunk(run_dir: str | os.PathLike, name: str, keys: Keys = None, views: tuple[str, ...] = ()) -> Steps:
    """Every step of chunk ``name`` (see :func:`chunk_names`)."""
    return _block(name, _load(Path(run_dir) / name, keys, views), tuple(views))


def iter_chunks(run_dir: str | os.PathLike, keys: Keys = None, views: tuple[str, ...] = ()) -> Iterator[Steps]:
    """Every chunk of a run as a :class:`Steps` block, stream by stream in time order."""
    for name in chunk_names(run_dir):
        yield read_chunk(run_dir, name, keys, views)


def add_step_key(run_dir: str | os.PathLike, name: str, key: str, values: np.ndarray) -> None:
    """Rewrite chunk ``name`` atomically with one more per-step array (``sensei relabel``'s r_sem)."""
    path = Path(run_dir) / name
    chunk = _load(path, None, (), whole=True)
    if len(values) != _length(chunk):
        raise ValueError(f"{key}: {len(values)} values for the {_length(chunk)} steps of {name}")
    chunk[key] = np.asarray(values)
    save_chunk(path, chunk)


def episode_ids(run_dir: str | os.PathLike) -> list[int]:
    """Run-unique episode ids in replay order (stream by stream, then time)."""
    ids: dict[int, None] = {}
    for name in chunk_names(run_dir):
        for episode in _load(Path(run_dir) / name, ("episode",), ())["episode"].tolist():
            ids.setdefault(int(episode), None)
    return list(ids)


def _episode(episode_id: int, parts: list[tuple[Steps, np.ndarray]]) -> Episode:
    """Join the rows ``rows`` of each block into one episode, in step order."""
    refs = [block.refs[t] for block, rows in parts for t in rows]
    common = set.intersection(*(set(block.values) for block, _ in parts))
    values = {k: np.concatenate([block.values[k][rows] for block, rows in parts]) for k in sorted(common)}
    frames = {view: [block.frames[view][t] for block, rows in parts for t in rows] for view in parts[0][0].frames}
    if "step" in values:
        order = np.argsort(values["step"], kind="stable")
        refs = [refs[i] for i in order]
        values = {k: v[order] for k, v in values.items()}
        frames = {view: [frames[view][i] for i in order] for view in frames}
    return Episode(refs, values, frames, episode_id=episode_id)


def _with_episode(keys: Keys) -> Keys:
    return None if keys is None else tuple(dict.fromkeys((*keys, "episode", "step")))


def iter_episodes(run_dir: str | os.PathLike, keys: Keys = None, views: tuple[str, ...] = ()) -> Iterator[Episode]:
    """Every episode of a run, in replay order, with the chosen keys and views (plus episode, step).

    An episode lives in one stream; the last one of a stream may be unfinished (``is_last`` unset).
    """
    keys = _with_episode(keys)
    for paths in _streams(run_dir):
        open_parts: OrderedDict[int, list[tuple[Steps, np.ndarray]]] = OrderedDict()
        for name in paths:
            block = read_chunk(run_dir, name, keys, views)
            episodes = block.values["episode"]
            for episode in dict.fromkeys(episodes.tolist()):
                open_parts.setdefault(int(episode), []).append((block, np.flatnonzero(episodes == episode)))
            here = set(episodes.tolist())
            while open_parts and next(iter(open_parts)) not in here:
                episode, parts = open_parts.popitem(last=False)
                yield _episode(episode, parts)
        for episode, parts in open_parts.items():
            yield _episode(episode, parts)


def load_episode(run_dir: str | os.PathLike, episode_id: int, keys: Keys = None,
                 views: tuple[str, ...] = ()) -> Episode:
    """One episode by id (see :func:`episode_ids`); SenseiError when the replay does not hold it."""
    keys = _with_episode(keys)
    parts = []
    for name in chunk_names(run_dir):
        if episode_id not in _load(Path(run_dir) / name, ("episode",), ())["episode"]:
            continue
        block = read_chunk(run_dir, name, keys, views)
        parts.append((block, np.flatnonzero(block.values["episode"] == episode_id)))
    if not parts:
        raise SenseiError(f"episode {episode_id} is not in {run_dir}'s replay")
    return _episode(int(episode_id), parts)


def _streams(run_dir: str | os.PathLike) -> list[list[str]]:
    """Chunk names grouped by stream, each group in sequence order."""
    groups: dict[str, list[str]] = {}
    for name in chunk_names(run_dir):
        groups.setdefault(str(Path(name).parent), []).append(name)
    return list(groups.values())
