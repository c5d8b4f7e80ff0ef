"""Plots of run folders: interaction counts per method (with error bars) and task-reward curves.

Runs are grouped by method (one method, several seeds): ``{"sensei": [dir1, dir2], "p2e": [...]}``.
Everything is read from the run folders' ``episodes.jsonl``, up to their checkpoint's env step
(:func:`sensei.report.replay_io.episode_records`).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from sensei.report.replay_io import episode_records
from sensei.utils import atomic_save

Runs = dict[str, list[Path]]


def interaction_totals(run_dir: str | os.PathLike) -> dict[str, int]:
    """Summed interaction counts over every finished episode of a run (up to its checkpoint)."""
    totals: dict[str, int] = {}
    for record in episode_records(run_dir):
        for key, value in record.items():
            if key.startswith("interactions/"):
                name = key.split("/", 1)[1]
                totals[name] = totals.get(name, 0) + int(value)
    return totals


def pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out: str | os.PathLike) -> Path:
    """Write ``fig`` as a PNG at ``out`` (parents created) and close it."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    try:
        atomic_save(out, lambda tmp: fig.savefig(tmp, format="png", dpi=120))  # a full disk: one line naming it
    finally:
        pyplot().close(fig)
    return out


def plot_interactions(runs: Runs, out: str | os.PathLike, title: str = "Interactions during exploration") -> Path:
    """Grouped bars: mean interaction count per method with the std over seeds as error bars."""
    plt = pyplot()
    per_method = {m: [interaction_totals(d) for d in dirs] for m, dirs in runs.items()}
    names = sorted({n for totals in per_method.values() for t in totals for n in t})
    if not names:
        names = ["(none)"]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(names) * max(1, len(runs)) / 2 + 2), 4))
    width = 0.8 / max(1, len(runs))
    x = np.arange(len(names))
    for k, (method, totals) in enumerate(per_method.items()):
        values = np.array([[t.get(n, 0) for n in names] for t in totals], dtype=float)
        mean = values.mean(0) if len(values) else np.zeros(len(names))
        std = values.std(0) if len(values) > 1 else np.zeros(len(names))
        ax.bar(x + (k - (len(runs) - 1) / 2) * width, mean, width, yerr=std, capsize=3,
               label=f"{method} (n={len(totals)})")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha="right")
    ax.set_ylabel("count (summed over episodes)")
    ax.set_title(title)
    ax.legend()
    return save_figure(fig, out)


def binned(run_dir: str | os.PathLike, key: str, grid: np.ndarray) -> np.ndarray:
    """Mean of episode ``key`` over the episodes finished in each bin of ``grid``, carried forward
    through bins where none finished (NaN before the first episode)."""
    records = episode_records(run_dir)
    if not records:
        return np.full(len(grid), np.nan)
    steps = np.array([r["env_steps"] for r in records], dtype=float)
    values = np.array([r.get(key, np.nan) for r in records], dtype=float)
    edges = np.concatenate([[0.0], grid])
    out, last = np.full(len(grid), np.nan), np.nan
    for i in range(len(grid)):
        sel = (steps > edges[i]) & (steps <= edges[i + 1])
        if sel.any():
            last = float(np.nanmean(values[sel]))
        out[i] = last
    return out


def plot_curves(runs: Runs, out: str | os.PathLike, key: str = "return", bins: int = 20,
                title: str = "Task reward per episode during exploration") -> Path:
    """Episode ``key`` against env steps, mean over seeds with a band of one std."""
    plt = pyplot()
    max_step = max((r["env_steps"] for dirs in runs.values() for d in dirs for r in episode_records(d)), default=1)
    grid = np.linspace(max_step / bins, max_step, bins)
    fig, ax = plt.subplots(figsize=(6, 4))
    styles = ("-", "--", ":", "-.")  # lines that coincide (e.g. all at 0) stay visible
    for k, (method, dirs) in enumerate(runs.items()):
        curves = np.array([binned(d, key, grid) for d in dirs])
        with warnings.catch_warnings():  # bins before a seed's first episode are NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(curves, 0) if len(curves) else grid * np.nan
            std = np.nanstd(curves, 0) if len(curves) > 1 else np.zeros_like(mean)
        ax.plot(grid, mean, styles[k % len(styles)], linewidth=2, label=f"{method} (n={len(dirs)})")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"episode {key}")
    ax.set_title(title)
    ax.legend()
    return save_figure(fig, out)
