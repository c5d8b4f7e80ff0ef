"""``sensei distill``: from label stores to a reward-model checkpoint in one call."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from sensei import guard
from sensei.config import DistillConfig
from sensei.errors import SenseiError
from sensei.motif.data import load_preferences
from sensei.motif.grid import grid_search
from sensei.motif.train import train_reward_model
from sensei.paths import ANNOTATIONS_DIR, MOTIF_DIR
from sensei.paths import label_store_paths as find_label_stores
from sensei.results import TrainResult


def distill(run_dir: str | os.PathLike[str], label_paths: list[str | os.PathLike[str]] | None = None,
            out_dir: str | os.PathLike[str] | None = None,
            cfg: DistillConfig | None = None, grid: bool = False, workers: int = 1,
            progress: bool = True) -> TrainResult:
    """Train R_psi on the labels of ``label_paths`` (default: the run's one label store) into ``out_dir``."""
    cfg = cfg or DistillConfig()
    run_dir = Path(run_dir)
    if not label_paths:
        found = find_label_stores(run_dir)
        if len(found) != 1:
            listed = ", ".join(map(str, found)) or "none"
            raise SenseiError(f"pass --labels: {run_dir / ANNOTATIONS_DIR} holds {len(found)} label stores ({listed})")
        label_paths = found
    out_dir = Path(out_dir) if out_dir is not None else run_dir / MOTIF_DIR
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        data = load_preferences(list(label_paths), run_dir=run_dir)

    with guard.hold(out_dir, "reward model folder"), guard.sigterm_as_interrupt():  # one process per folder
        if grid:
            best, _ = grid_search(data, out_dir, cfg, workers=workers, progress=progress)
            return best
        return train_reward_model(data, out_dir, cfg, progress=progress)
