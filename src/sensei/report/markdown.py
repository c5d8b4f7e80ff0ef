"""A short markdown report over run folders: what each run is, a table of interaction counts and the plots.

It opens with what each run is (behaviour, env, model size, and the env steps, updates and
episodes of its checkpoint), so that an untrained world model's noise is not read as a broken
one; every count after it covers what the checkpoints hold (see :mod:`sensei.report.replay_io`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from sensei import paths
from sensei.errors import SenseiError
from sensei.report.plots import Runs, interaction_totals, plot_curves, plot_interactions
from sensei.report.replay_io import checkpoint_summary, episode_records
from sensei.utils import atomic_write_text


def run_facts(run_dir: str | os.PathLike) -> dict[str, str]:
    """What a run is, as the report's first table shows it: behaviour, env, model size, env steps, updates,
    episodes ("-" where the folder does not say)."""
    from sensei.config import from_dict, read_config

    run_dir = Path(run_dir)
    summary = checkpoint_summary(run_dir)
    cfg = None
    try:
        if summary is not None and summary.get("config"):
            cfg = from_dict(summary["config"])
        elif (run_dir / paths.CONFIG_FILE).exists():
            cfg = read_config(run_dir / paths.CONFIG_FILE)
    except SenseiError:
        cfg = None
    counters = (summary or {}).get("counters") or {}
    size = "-"
    if cfg is not None:
        a = cfg.agent
        size = f"{a.size} (deter {a.deter}, units {a.units}, cnn {a.cnn_depth})"
        from sensei.config.behaviors import BEHAVIOR_TABLE

        entry = BEHAVIOR_TABLE.get(cfg.behavior.name)
        if entry is not None and entry.model_free:
            size = "Stable-Baselines3 CNN policy"
    return {"behaviour": cfg.behavior.name if cfg is not None else "-", "env": cfg.env.id if cfg is not None else "-",
            "model": size,
            **{k: str(counters[k]) if k in counters else "-" for k in ("env_steps", "updates", "episodes")}}


def runs_table(runs: Runs) -> list[str]:
    """Markdown lines: one row per run folder saying what it is (see :func:`run_facts`)."""
    lines = ["## What was run", "",
             "Counts below cover what each run's checkpoint holds (steps logged after it are left out).", "",
             "| method | run | behaviour | env | model | env steps | updates | episodes |",
             "|---|---|---|---|---|---|---|---|"]
    for method, dirs in runs.items():
        for d in dirs:
            f = run_facts(d)
            lines.append(f"| {method} | `{Path(d).name}` | {f['behaviour']} | {f['env']} | {f['model']} | "
                         f"{f['env_steps']} | {f['updates']} | {f['episodes']} |")
    return lines + [""]


def table_row(cells: list[str]) -> str:
    """One markdown table row: ``| a | b |`` (as many cells as given, so header and separator agree)."""
    return "| " + " | ".join(cells) + " |"


def mean_spread(values: np.ndarray) -> str:
    """``mean ± std`` over seeds; the mean alone for one seed (there is no spread to show)."""
    values = np.asarray(values, float)
    return f"{values.mean():.1f}" if len(values) < 2 else f"{values.mean():.1f} ± {values.std():.1f}"


def write_report(runs: Runs, out_dir: str | os.PathLike, title: str = "sensei report",
                 extra_images: Mapping[str, str | os.PathLike[str]] | None = None,
                 notes: list[str] | None = None) -> Path:
    """Write ``out_dir/report.md`` with its PNGs beside it; returns the report's path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = sorted({n for dirs in runs.values() for d in dirs for n in interaction_totals(d)})
    bars = plot_interactions(runs, out_dir / "interactions.png") if names else None  # no empty chart
    curves = plot_curves(runs, out_dir / "task_reward.png")
    lines = [f"# {title}", ""]
    lines += runs_table(runs)
    lines += list(notes or [])
    if notes:
        lines.append("")
    one_seed = all(len(dirs) < 2 for dirs in runs.values())
    lines += ["## Interactions during exploration (" + ("one seed each" if one_seed else "mean ± std over seeds")
              + ")", ""]
    lines += [table_row(["method", "seeds", "episodes", *names]), table_row(["---"] * (3 + len(names)))]
    for method, dirs in runs.items():
        totals = [interaction_totals(d) for d in dirs]
        episodes = [len(episode_records(d)) for d in dirs]
        cells = [mean_spread(np.array([t.get(n, 0) for t in totals], float)) for n in names]
        lines.append(table_row([method, str(len(dirs)), str(int(np.sum(episodes))), *cells]))
    lines += [""] + ([f"![interactions]({bars.name})", ""] if bars is not None else
                     ["The env reports no interactions (`env.interaction_names` is empty), so there is no chart.", ""])
    lines += ["## Task reward during exploration", "", f"![task reward]({curves.name})", ""]
    for caption, image in (extra_images or {}).items():
        image = Path(image)
        lines += [f"## {caption}", "", f"![{caption}]({os.path.relpath(image, out_dir)})", ""]
    lines += ["## Runs", ""]
    lines += [f"- {method}: " + ", ".join(f"`{d}`" for d in dirs) for method, dirs in runs.items()]
    report = out_dir / paths.REPORT_FILE
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report
