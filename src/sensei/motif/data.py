"""Preference data for R_psi: label stores (SQLite) joined with the frames of the replay.

A label store is the SQLite file an annotation job writes, read here through
:class:`sensei.labeling.store.LabelStore` (only ``meta`` and the done pairs); the frames come
from the replay through :mod:`sensei.data.reader`. Labels are canonical:
0 = a more interesting, 1 = b, 2 = both/equal, 3 = no clue; ``swapped`` only records the
presentation order, which the annotator has already undone. A row that cannot be used (a
half-written label, a bad reference, a missing chunk or frame) is skipped with a
:class:`SkippedLabelWarning` naming it.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sensei.data.reader import try_read_steps
from sensei.errors import SenseiError
from sensei.labeling.store import LabelStore
from sensei.labeling.store_report import invalid_summary
from sensei.paths import ANNOTATIONS_DIR, MOTIF_SPLIT_FILE, REPLAY_DIR
from sensei.utils import atomic_write_text

LABEL_A, LABEL_B, LABEL_TIE, LABEL_UNKNOWN = 0, 1, 2, 3
MAX_NAMED_WARNINGS = 20  # after that many skipped rows per store, one summary warning


class SkippedLabelWarning(UserWarning):
    """A label row was skipped (corrupt, half-written, or its frames are missing)."""


@dataclass
class PreferenceData:
    """Pairs of stored steps with canonical labels; frames are deduplicated per step."""

    frames: np.ndarray  # (M, H, W, 3) uint8, one per distinct step
    vectors: np.ndarray | None  # (M, D) float32, or None when the steps carry no vector
    index_a: np.ndarray  # (N,) int64 into frames
    index_b: np.ndarray  # (N,) int64
    labels: np.ndarray  # (N,) int64 in {0, 1, 2}
    keys: list[str]  # (N,) stable pair keys "<source>:<pair id>", used by the split
    sources: list[dict[str, Any]] = field(default_factory=list)  # one summary per label store
    skipped: list[str] = field(default_factory=list)  # "<store>: pair <id>: <reason>"

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def input_size(self) -> tuple[int, int]:
        return (int(self.frames.shape[1]), int(self.frames.shape[2]))

    @property
    def vector_dim(self) -> int:
        return 0 if self.vectors is None else int(self.vectors.shape[1])

    def subset(self, rows: np.ndarray) -> PreferenceData:
        """The pairs at ``rows`` (indices or a boolean mask), sharing the frame array."""
        rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows, np.int64)
        return PreferenceData(self.frames, self.vectors, self.index_a[rows], self.index_b[rows],
                              self.labels[rows], [self.keys[i] for i in rows], self.sources, self.skipped)

    def used_steps(self) -> np.ndarray:
        """Indices into ``frames`` of the steps these pairs use."""
        return np.unique(np.concatenate([self.index_a, self.index_b]))


def _resolve_run_dir(meta: dict[str, str], db_path: Path, fallback: Path | None) -> Path:
    """Where the refs are relative to: the run folder holding the store (so a copied or moved run reads
    its own replay), else meta 'run_dir' (a store kept elsewhere), else ``fallback``."""
    candidates = []
    if db_path.absolute().parent.parent.name == ANNOTATIONS_DIR:
        candidates.append(db_path.absolute().parents[2])  # RUN_DIR/annotations/<job>/labels.sqlite
    if meta.get("run_dir"):
        candidates.append(Path(meta["run_dir"]))
    if fallback is not None:
        candidates.append(Path(fallback))
    for run_dir in candidates:
        if (run_dir / REPLAY_DIR).is_dir():
            return run_dir
    raise SenseiError(f"{db_path}: cannot find the run folder its pairs refer to (tried "
                      f"{', '.join(map(str, candidates)) or 'nothing'}); pass the run folder as RUN_DIR")


def _parse_label(value: Any) -> int | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        return None
    value = int(value)
    return value if value in (LABEL_A, LABEL_B, LABEL_TIE, LABEL_UNKNOWN) else None


def _load_steps(run_dir: Path, view: str, refs: set[str]) -> dict[str, tuple[np.ndarray, np.ndarray | None] | str]:
    """Frame and vector of each ref, or the reason it cannot be loaded; each chunk is read once."""
    out: dict[str, tuple[np.ndarray, np.ndarray | None] | str] = {}
    for ref, step in try_read_steps(run_dir, refs, keys=("vector",), views=(view,)).items():
        if isinstance(step, str):
            out[ref] = step
        else:
            out[ref] = (step.frames[view], None if step.vector is None else step.vector.astype(np.float32))
    return out


def load_preferences(label_paths: list[str | os.PathLike], run_dir: str | os.PathLike | None = None,
                     view: str | None = None) -> PreferenceData:
    """Read done, usable pairs of one or more label stores and load their frames from the replay."""
    from sensei.envs.base import resize

    step_index: dict[tuple[str, str], int] = {}
    frames: list[np.ndarray] = []
    vectors: list[np.ndarray | None] = []
    index_a, index_b, labels, keys = [], [], [], []
    sources, skipped = [], []
    resized = 0
    for source_id, label_path in enumerate(map(Path, label_paths)):
        with LabelStore(label_path, readonly=True) as store:
            meta = store.meta()
            rows = store.done_pairs()
            models = store.models()
        store_run_dir = _resolve_run_dir(meta, label_path, Path(run_dir) if run_dir else None)
        store_view = meta.get("train_view") or "main"
        if view is None:
            view = store_view
        elif store_view != view:
            raise SenseiError(f"{label_path} labels frame {store_view!r} but the other stores use {view!r}; "
                              "distill stores of one view together")
        store_skipped: list[str] = []
        unknown = used = ties = 0
        usable = []
        for pair_id, ref_a, ref_b, raw_label in rows:
            label = _parse_label(raw_label)
            if label is None:
                store_skipped.append(f"{label_path}: pair {pair_id}: label {raw_label!r} is not 0, 1, 2 or 3")
            elif label == LABEL_UNKNOWN:
                unknown += 1
            else:
                usable.append((pair_id, str(ref_a), str(ref_b), label))
        loaded = _load_steps(store_run_dir, view, {ref for row in usable for ref in row[1:3]})
        for pair_id, ref_a, ref_b, label in usable:
            steps = [loaded[ref_a], loaded[ref_b]]
            failed = [step for step in steps if isinstance(step, str)]
            if failed:
                store_skipped.append(f"{label_path}: pair {pair_id}: {failed[0]}")
                continue
            pair_index = []
            for ref, (frame, vector) in zip((ref_a, ref_b), steps):
                key = (str(store_run_dir.resolve()), str(ref))
                if key not in step_index:
                    if frames and frame.shape != frames[0].shape:
                        frame = resize(frame, frames[0].shape[:2])
                        resized += 1
                    step_index[key] = len(frames)
                    frames.append(frame)
                    vectors.append(vector)
                pair_index.append(step_index[key])
            index_a.append(pair_index[0])
            index_b.append(pair_index[1])
            labels.append(label)
            keys.append(f"{source_id}:{pair_id}")
            used += 1
            ties += label == LABEL_TIE
        _warn_skipped(label_path, store_skipped)
        skipped += store_skipped
        sources.append({"path": str(label_path.resolve()), "run_dir": str(store_run_dir.resolve()),
                        "view": view, "annotator": meta.get("annotator"), "model": meta.get("model"),
                        "models": models,
                        "prompt": meta.get("prompt"), "prompt_version": meta.get("prompt_version"),
                        "env": meta.get("env"), "used": used, "ties": ties, "unknown_dropped": unknown,
                        "skipped": len(store_skipped)})
    if resized:
        warnings.warn(f"{resized} frames had another size than the first ({frames[0].shape[:2]}) and were "
                      "resized to it", SkippedLabelWarning, stacklevel=2)
    if not labels:
        reports = {path: _report(path) for path in label_paths}
        found = "; ".join(f"{path}: {invalid_summary(report)}" for path, report in reports.items())
        raise SenseiError(f"no usable labelled pairs (status 'done', label 0, 1 or 2) in {found}",
                          fix=_no_labels_fix(list(reports.values()), sources))
    have_vector = [v is not None for v in vectors]
    if any(have_vector) and not all(have_vector):
        warnings.warn("some steps carry a 'vector' and others do not: training on frames alone",
                      SkippedLabelWarning, stacklevel=2)
    stacked_vectors = np.stack(vectors).astype(np.float32) if all(have_vector) else None
    return PreferenceData(np.stack(frames).astype(np.uint8), stacked_vectors,
                          np.asarray(index_a, np.int64), np.asarray(index_b, np.int64),
                          np.asarray(labels, np.int64), keys, sources, skipped)


def _report(path: str | os.PathLike) -> dict[str, Any]:
    with LabelStore(path, readonly=True) as store:
        return store.report()


def _no_labels_fix(reports: list[dict[str, Any]], sources: list[dict[str, Any]]) -> str:
    """What to do when no store gave a usable pair, from why their pairs are not usable."""
    runs = sorted({s["run_dir"] for s in sources})
    run = runs[0] if len(runs) == 1 else "RUN_DIR"
    if any(r["unparseable_pairs"] for r in reports):
        return (f"the model's replies gave no answer: make it answer with one digit (another model or --prompt), "
                f"then re-ask those pairs with `sensei annotate {run} --reask-unparseable`")
    if any(r["pairs"]["pending"] for r in reports):
        return f"label the pending pairs: re-run `sensei annotate {run}` with the same settings"
    return f"annotate more pairs (`sensei annotate {run} --pairs N`)"


def _warn_skipped(label_path: Path, reasons: list[str]) -> None:
    for reason in reasons[:MAX_NAMED_WARNINGS]:
        warnings.warn(f"skipped {reason}", SkippedLabelWarning, stacklevel=3)
    if len(reasons) > MAX_NAMED_WARNINGS:
        warnings.warn(f"{label_path}: {len(reasons) - MAX_NAMED_WARNINGS} more pairs skipped",
                      SkippedLabelWarning, stacklevel=3)


def make_split(keys: list[str], val_fraction: float, seed: int) -> dict[str, Any]:
    """A random train/val split of pair keys (at least one pair on each side when possible)."""
    if not 0.0 < val_fraction < 1.0:
        raise SenseiError(f"val_fraction must lie in (0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(len(keys))
    n_val = int(round(val_fraction * len(keys)))
    n_val = min(max(n_val, 1), len(keys) - 1) if len(keys) > 1 else 0
    val = sorted(keys[i] for i in order[:n_val])
    train = sorted(keys[i] for i in order[n_val:])
    return {"seed": seed, "val_fraction": val_fraction, "train": train, "val": val}


def save_split(folder: str | os.PathLike, split: dict[str, Any]) -> None:
    """Write the split as ``split.json`` into a training folder."""
    atomic_write_text(Path(folder) / MOTIF_SPLIT_FILE, json.dumps(split) + "\n")


def load_split(folder: str | os.PathLike) -> dict[str, Any] | None:
    """The saved split of a training folder, or None."""
    path = Path(folder) / MOTIF_SPLIT_FILE
    return json.loads(path.read_text()) if path.exists() else None


def apply_split(data: PreferenceData, split: dict[str, Any]) -> tuple[PreferenceData, PreferenceData, int]:
    """(train, val, number of pairs in neither): pairs labelled after the split was made are left out."""
    train_keys, val_keys = set(split["train"]), set(split["val"])
    in_train = np.array([k in train_keys for k in data.keys], bool)
    in_val = np.array([k in val_keys for k in data.keys], bool)
    return data.subset(in_train), data.subset(in_val), int((~in_train & ~in_val).sum())
