"""How does a KeyChest run reach the key, episode by episode, and where do its failed episodes spend their time?

``motif_gate.py`` counts key episodes per 1000 steps; this says why a run has few: does it fetch the key late, or
never, and when never, does it keep searching (many distinct cells in the episode's second half, as uniform acting
does) or settle somewhere (a few cells: a corner, or in view of the target, which R_psi rates above nothing)?

    python benchmarks/reach_stats.py RUN [RUN ...]       # exploration runs or a D_init (any run folder with replay/)

Prints per run: finished episodes, the share that held the key, the quartiles of the first held step, and over the
episodes that never held it: the distinct agent cells in their second half (median and range) and how many spent
most of their second half (> ``--settled``) with the target in view; and how their actions drifted there: the
median over those episodes of the KL divergence of their second half's action frequencies from uniform (nats;
uniform acting over 400 steps of 5 actions scores ~0.005 by chance, a fixed drift of .05 toward one side adds
0.013, of .10 0.052: `random_reach.py --probs`' rows) and of the share of steps on which the agent did not move
(bumps, and KeyChest's OPEN away from the chest; uniform acting on KeyChest
~0.51). Reads the stored oracle keys and actions only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

KEYS = ("oracle/has_key", "oracle/target_in_view", "oracle/agent_x", "oracle/agent_y", "is_last", "action")


def episode_reach(values: dict[str, np.ndarray]) -> dict[str, float | int | None]:
    """One episode: the first step holding the key (None: never), and over its second half the distinct (x, y)
    cells the agent stood on, the share of steps with the target in view, and (with ``action``, one-hot) the KL
    divergence of its action frequencies from uniform and the share of steps that left the agent where it was."""
    held = np.flatnonzero(values["oracle/has_key"] > 0)
    start = len(values["oracle/has_key"]) // 2
    late = slice(start, None)
    xs, ys = values["oracle/agent_x"], values["oracle/agent_y"]
    cells = set(zip(xs[late].tolist(), ys[late].tolist()))
    out: dict[str, float | int | None] = {
        "t_key": int(held[0]) if len(held) else None,
        "late_cells": len(cells), "late_target_in_view": float(np.mean(values["oracle/target_in_view"][late]))}
    if "action" in values and len(xs) - start > 1:
        # the action stored with a step is the one that led to it (DreamerV3's replay): step t's action moved the
        # agent from t-1 to t
        actions = np.asarray(values["action"])[start + 1:].argmax(-1)
        freq = np.bincount(actions, minlength=values["action"].shape[-1]) / len(actions)
        nonzero = freq > 0
        out["late_action_kl"] = float(np.sum(freq[nonzero] * np.log(freq[nonzero] * len(freq))))
        moved = (np.diff(xs[start:]) != 0) | (np.diff(ys[start:]) != 0)
        out["late_stay"] = float(1.0 - moved.mean())
    return out


def summarize(episodes: list[dict], settled: float = 0.85) -> dict[str, float | int | list]:
    """The key share, first-held-step quartiles, and the failed episodes' second-half cells and target views."""
    t_key = np.array([e["t_key"] for e in episodes if e["t_key"] is not None], dtype=float)
    failed = [e for e in episodes if e["t_key"] is None]
    cells = np.array([e["late_cells"] for e in failed], dtype=float)
    return {
        "episodes": len(episodes),
        "key_share": len(t_key) / len(episodes) if episodes else float("nan"),
        "t_key_quartiles": np.percentile(t_key, [25, 50, 75]).tolist() if len(t_key) else [],
        "failed": len(failed),
        "failed_late_cells_median": float(np.median(cells)) if len(cells) else float("nan"),
        "failed_late_cells_range": [int(cells.min()), int(cells.max())] if len(cells) else [],
        "failed_settled_at_target": sum(e["late_target_in_view"] > settled for e in failed),
        "failed_late_action_kl_median": _median(failed, "late_action_kl"),
        "failed_late_stay_median": _median(failed, "late_stay"),
    }


def _median(episodes: list[dict], key: str) -> float:
    values = [e[key] for e in episodes if e.get(key) is not None]
    return float(np.median(values)) if values else float("nan")


def run_reach(run_dir: Path, settled: float = 0.85) -> dict:
    """:func:`summarize` over a run's finished episodes (the one still being played is left out)."""
    from sensei.data import reader

    episodes = [episode_reach(e.values) for e in reader.iter_episodes(run_dir, KEYS) if e.values["is_last"][-1]]
    return summarize(episodes, settled)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run folder(s) with a replay/")
    parser.add_argument("--settled", type=float, default=0.85,
                        help="a failed episode counts as settled at the target above this share of its second half")
    args = parser.parse_args(argv)
    print("| run | episodes | key share | first held step (quartiles) | failed | their 2nd-half cells: median "
          "(range) | settled in view of the target | 2nd-half action KL from uniform (median, nats) | 2nd-half "
          "steps not moved (median) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        s = run_reach(run, args.settled)
        quart = " / ".join(f"{q:.0f}" for q in s["t_key_quartiles"]) or "-"
        span = "-".join(str(c) for c in s["failed_late_cells_range"]) or "-"
        print(f"| {run} | {s['episodes']} | {s['key_share']:.3f} | {quart} | {s['failed']} | "
              f"{s['failed_late_cells_median']:.0f} ({span}) | {s['failed_settled_at_target']} | "
              f"{s['failed_late_action_kl_median']:.3f} | {s['failed_late_stay_median']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
