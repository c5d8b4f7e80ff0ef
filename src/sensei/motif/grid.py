"""Grid search over R_psi's training hyperparameters, picked by validation loss.

Every combination trains in its own resumable folder ``<out>/grid/<name>/`` on one shared
train/val split; the results table goes to ``<out>/grid_results.csv`` and ``.md``, and the
winner's checkpoint is copied to ``<out>`` itself so that the folder loads as a reward model.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import torch

from sensei.config import DistillConfig
from sensei.motif.data import PreferenceData, load_split, make_split, save_split
from sensei.motif.model import METADATA_FILE, WEIGHTS_FILE
from sensei.motif.train import train_reward_model
from sensei.results import TrainResult
from sensei.utils import atomic_save, atomic_write_text

RESULTS_CSV = "grid_results.csv"
RESULTS_MD = "grid_results.md"
_COLUMNS = ("name", "batch_size", "lr", "weight_decay", "channels_max", "best_epoch", "epochs_done",
            "val_loss", "val_accuracy")


def grid_configs(cfg: DistillConfig) -> list[tuple[str, DistillConfig]]:
    """Every (batch size, lr, weight decay, width) combination of ``cfg``'s grid, with a folder name."""
    out = []
    for batch_size, lr, weight_decay, channels_max in itertools.product(
            cfg.grid_batch_size, cfg.grid_lr, cfg.grid_weight_decay, cfg.grid_channels_max):
        trial = dataclasses.replace(cfg, batch_size=int(batch_size), lr=float(lr),
                                    weight_decay=float(weight_decay), channels_max=int(channels_max))
        out.append((f"bs{batch_size}_lr{lr:g}_wd{weight_decay:g}_w{channels_max}", trial))
    return out


def _run_trial(data: PreferenceData, folder: Path, cfg: DistillConfig, split: dict[str, Any],
               progress: bool, threads: int | None) -> TrainResult:
    if threads is not None:
        torch.set_num_threads(threads)
    return train_reward_model(data, folder, cfg, split=dict(split), progress=progress)


def grid_search(data: PreferenceData, out_dir: str | Path, cfg: DistillConfig, workers: int = 1,
                progress: bool = True) -> tuple[TrainResult, list[TrainResult]]:
    """Train every grid combination (sequentially unless ``workers > 1``); returns (best, all)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    split = load_split(out_dir)
    if split is None:
        split = make_split(data.keys, cfg.val_fraction, cfg.seed)
        split["sources"] = [s["path"] for s in data.sources]
        save_split(out_dir, split)
    trials = grid_configs(cfg)
    if workers <= 1:
        results = [_run_trial(data, out_dir / "grid" / name, trial, split, progress, None)
                   for name, trial in trials]
    else:
        # Split the cores torch would use between the workers instead of oversubscribing them.
        threads = max(1, torch.get_num_threads() // workers)
        import multiprocessing

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_run_trial, data, out_dir / "grid" / name, trial, split, False, threads)
                       for name, trial in trials]
            results = [f.result() for f in futures]
    names = [name for name, _ in trials]
    _write_table(out_dir, names, results)
    finite = [i for i, r in enumerate(results) if math.isfinite(r.val_loss)]
    best_index = min(finite, key=lambda i: results[i].val_loss)
    _promote(out_dir, names[best_index], results[best_index])
    return results[best_index], results


def _write_table(out_dir: Path, names: list[str], results: list[TrainResult]) -> None:
    rows = [{"name": name, "batch_size": r.config.batch_size, "lr": r.config.lr,
             "weight_decay": r.config.weight_decay, "channels_max": r.config.channels_max,
             "best_epoch": r.best_epoch, "epochs_done": r.epochs_done, "val_loss": r.val_loss,
             "val_accuracy": r.val_accuracy} for name, r in zip(names, results)]
    rows.sort(key=lambda row: (not math.isfinite(row["val_loss"]), row["val_loss"]))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out_dir / RESULTS_CSV, buf.getvalue())
    lines = ["| " + " | ".join(_COLUMNS) + " |", "|" + "---|" * len(_COLUMNS)]
    for row in rows:
        cells = [f"{row[c]:.4g}" if isinstance(row[c], float) else str(row[c]) for c in _COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    atomic_write_text(out_dir / RESULTS_MD, "\n".join(lines) + "\n")


def _promote(out_dir: Path, name: str, result: TrainResult) -> None:
    """Copy the winning trial's checkpoint into ``out_dir``, weights first (metadata names the hash)."""
    atomic_save(out_dir / WEIGHTS_FILE, lambda tmp: shutil.copyfile(result.out_dir / WEIGHTS_FILE, tmp))
    metadata = json.loads((result.out_dir / METADATA_FILE).read_text())
    metadata["grid"] = {"winner": name, "trials": str(out_dir / RESULTS_CSV)}
    atomic_write_text(out_dir / METADATA_FILE, json.dumps(metadata, indent=2) + "\n")
