"""The pictures a run or pipeline report embeds beside its curves: open-loop predictions and coverage maps."""

from __future__ import annotations

import os
from pathlib import Path

from sensei import paths
from sensei.config import read_config
from sensei.errors import SenseiError


def openloop_pictures(run_dir: str | os.PathLike, out_dir: str | os.PathLike, label: str,
                      sequences: int = 4) -> tuple[dict[str, Path], list[str]]:
    """Open-loop strip + GIF of one run's world model: ({caption: path}, notes); empty if none fits."""
    import json

    from sensei.report.openloop import CONTEXT, HORIZON, write_openloop
    from sensei.trained import agent_from  # torch: loaded when the pictures are drawn

    agent = agent_from(run_dir).agent
    paths = write_openloop(agent, run_dir, out_dir, count=sequences)
    if paths is None:
        return {}, [f"No open-loop pictures for {label}: its replay holds no {CONTEXT + HORIZON // 4} "
                    "steps of one episode in one chunk."]
    summary = json.loads(Path(paths["summary"]).read_text())
    from sensei.report.replay_io import checkpoint_summary

    counters = (checkpoint_summary(run_dir) or {}).get("counters") or {}
    trained = (f" (after {counters['updates']} updates on {counters['env_steps']} env steps)"
               if "updates" in counters and "env_steps" in counters else "")
    what = "image MSE (the symbolic cells drawn as tiles)" if agent.world_model.obs_key == "cells" else "image MSE"
    notes = [f"Open-loop world model of {label}{trained}: {what} {summary['mse_context']:.4f} over the "
             f"{CONTEXT} observed steps, {summary['mse_imagined']:.4f} over the {summary['imagined']} imagined ones "
             f"({summary['sequences']} sequences; pixels in [0, 1])."]
    return {f"Open-loop predictions of the {label} world model (truth / prediction / error)": paths["strip"],
            f"Open-loop predictions of the {label} world model, animated": paths["animation"]}, notes


def coverage_picture(runs: dict[str, list[Path]], out: str | os.PathLike) -> dict[str, Path]:
    """{caption: coverage map} of the methods side by side, or {} when the runs record no positions."""
    from sensei.report.coverage import plot_coverage

    first = next(d for dirs in runs.values() for d in dirs)
    try:
        path = plot_coverage(runs, read_config(Path(first) / paths.CONFIG_FILE), out)
    except SenseiError:  # not a grid env, or a replay from before positions were recorded
        return {}
    return {"Coverage: visits per cell and where the interactions happened": path}


def run_pictures(runs: dict[str, list[Path]], out_dir: str | os.PathLike,
                 openloop_runs: dict[str, Path], sequences: int = 4) -> tuple[dict[str, Path], list[str]]:
    """Coverage of ``runs`` and open-loop pictures of each of ``openloop_runs`` ({label: run}) in ``out_dir``."""
    out_dir = Path(out_dir)
    images: dict[str, Path] = {}
    notes: list[str] = []
    for label, run_dir in openloop_runs.items():
        more, text = openloop_pictures(run_dir, out_dir / f"openloop-{label}", label, sequences)
        images.update(more)
        notes += text
    images.update(coverage_picture(runs, out_dir / "coverage.png"))
    return images, notes
