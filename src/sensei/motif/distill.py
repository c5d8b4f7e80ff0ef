"""``sensei distill``: from label stores to a reward-model checkpoint in one call."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from sensei import guard
from sensei.config import DistillConfig
from sensei.errors import SenseiError
from sensei.labeling.store import LabelStore
from sensei.motif.data import load_preferences
from sensei.motif.grid import grid_search
from sensei.motif.train import train_reward_model
from sensei.paths import ANNOTATIONS_DIR, MOTIF_DIR
from sensei.results import TrainResult
from sensei.rundir import label_store_paths


def distill(run_dir: str | os.PathLike[str], label_paths: list[str | os.PathLike[str]] | None = None,
            out_dir: str | os.PathLike[str] | None = None,
            cfg: DistillConfig | None = None, grid: bool = False, workers: int = 1,
            progress: bool = True) -> TrainResult:
    """Train R_psi on the labels of ``label_paths`` (default: the run's one label store) into ``out_dir``."""
    cfg = cfg or DistillConfig()
    run_dir = Path(run_dir)
    if not label_paths:
        label_paths = _the_label_store(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else run_dir / MOTIF_DIR
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        data = load_preferences(list(label_paths), run_dir=run_dir)

    with guard.hold(out_dir, "reward model folder"), guard.sigterm_as_interrupt():  # one process per folder
        if grid:
            best, _ = grid_search(data, out_dir, cfg, workers=workers, progress=progress)
            return best
        return train_reward_model(data, out_dir, cfg, progress=progress)


def _the_label_store(run_dir: Path) -> list[Path]:
    """The run's label store: the only one, or the only one of several that holds labels."""
    found = label_store_paths(run_dir)
    if not found:
        raise SenseiError(f"{run_dir} has no label store ({run_dir / ANNOTATIONS_DIR}/JOB/labels.sqlite)",
                          fix=f"run `sensei annotate {run_dir}` first, or pass --labels PATH")
    if len(found) == 1:
        return found
    labelled = [path for path in found if _holds_labels(path)]
    if len(labelled) == 1:
        return labelled
    listed = ", ".join(map(str, labelled or found))
    what = f"{len(labelled)} of them hold labels" if labelled else "none of them holds labels yet"
    raise SenseiError(f"{run_dir / ANNOTATIONS_DIR} holds {len(found)} label stores and {what} ({listed})",
                      fix="pass --labels PATH (one or more)" if labelled else
                      f"label pairs with `sensei annotate {run_dir}` first")


def _holds_labels(path: Path) -> bool:
    with LabelStore(path, readonly=True) as store:
        return bool(store.done_pairs())
