"""A short markdown report over run folders: a table of interaction counts and the plots."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sensei import paths
from sensei.report.plots import Runs, interaction_totals, plot_curves, plot_interactions
from sensei.utils import atomic_write_text, read_jsonl


def write_report(runs: Runs, out_dir: str | os.PathLike, title: str = "sensei report",
                 extra_images: dict[str, str | os.PathLike] | None = None,
                 notes: list[str] | None = None) -> Path:
    """Write ``out_dir/report.md`` with its PNGs beside it; returns the report's path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bars = plot_interactions(runs, out_dir / "interactions.png")
    curves = plot_curves(runs, out_dir / "task_reward.png")
    lines = [f"# {title}", ""]
    lines += list(notes or [])
    if notes:
        lines.append("")
    names = sorted({n for dirs in runs.values() for d in dirs for n in interaction_totals(d)})
    lines += ["## Interactions during exploration (mean ± std over seeds)", ""]
    lines += ["| method | seeds | episodes | " + " | ".join(names) + " |",
              "|---|---|---|" + "---|" * len(names)]
    for method, dirs in runs.items():
        totals = [interaction_totals(d) for d in dirs]
        episodes = [len(read_jsonl(Path(d) / paths.EPISODES_FILE)) for d in dirs]
        cells = []
        for n in names:
            values = np.array([t.get(n, 0) for t in totals], float)
            cells.append(f"{values.mean():.1f} ± {values.std():.1f}")
        lines.append(f"| {method} | {len(dirs)} | {int(np.sum(episodes))} | " + " | ".join(cells) + " |")
    lines += ["", f"![interactions]({bars.name})", "", "## Task reward during exploration", "",
              f"![task reward]({curves.name})", ""]
    for caption, image in (extra_images or {}).items():
        image = Path(image)
        lines += [f"## {caption}", "", f"![{caption}]({os.path.relpath(image, out_dir)})", ""]
    lines += ["## Runs", ""]
    lines += [f"- {method}: " + ", ".join(f"`{d}`" for d in dirs) for method, dirs in runs.items()]
    report = out_dir / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report
