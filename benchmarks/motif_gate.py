"""The evidence preset's gate c (issue 31): does pure Motif follow an oracle-distilled R_psi better than random?

Reads the trial summaries of ``reports/cpu-reproduction/keychest-evidence-gate.yaml`` (written by
``sensei experiment SPEC --summaries DIR``) and compares ``motif`` with ``random`` over seeds on

* the mean R_psi per step of the frames each run visited (the seed's own R_psi, in units of its training-set
  std about its mean, so seeds with different R_psi are comparable), and
* episodes with the key picked up per 1000 env steps,

each as a mean with the experiment report's interval (95% percentile bootstrap over >= 3 seeds, rliable). The
gate holds when motif's interval lies above random's, without overlap, on both. Beside it (not the gate) it
prints motif minus random per seed: the two runs of a seed share its D_init and R_psi.

    python benchmarks/motif_gate.py reports/cpu-reproduction/keychest-evidence [--env minihack_KeyChest]
    python benchmarks/motif_gate.py SUMMARIES --variant LEVER --random-variant base   # a lever's motif runs only
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def metrics(interaction: str) -> dict:
    """The gate's two numbers of a summary."""
    return {"mean R_psi per step (standardised)": lambda s: s["r_psi"]["mean_standardized"],
            f"episodes with {interaction} per 1000 steps":
                lambda s: s["rates"].get(interaction, {}).get("episodes_per_1k", 0.0)}


def paired_differences(runs: dict[str, list[dict]], get) -> list[tuple[int, float]]:
    """motif minus random per seed both ran (each seed has its own D_init and R_psi, shared by its methods)."""
    random = {s["seed"]: get(s) for s in runs["random"]}
    return [(s["seed"], get(s) - random[s["seed"]]) for s in runs["motif"] if s["seed"] in random]


def load(summaries: Path, env: str, variant: str, method: str) -> list[dict]:
    folder = summaries / env / variant / "explore"
    return [json.loads(p.read_text()) for p in sorted(folder.glob(f"{method}-s*/summary.json"))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("summaries", type=Path)
    parser.add_argument("--env", default="minihack_KeyChest")
    parser.add_argument("--variant", default="base")
    parser.add_argument("--random-variant", default=None,
                        help="the variant whose random runs to compare with (default: --variant). Random acting "
                             "does not read the agent's settings, so a lever of the model or the policy can reuse "
                             "the base variant's random runs instead of repeating them")
    parser.add_argument("--min-updates", type=int, default=4000)
    parser.add_argument("--interaction", default="key_picked_up", help="the interaction counted per episode")
    args = parser.parse_args(argv)
    from sensei.experiment.stats import interval

    runs = {"motif": load(args.summaries, args.env, args.variant, "motif"),
            "random": load(args.summaries, args.env, args.random_variant or args.variant, "random")}
    short = [f"{m}-s{s['seed']} ({s['counters'].get('updates')} updates)" for m, rows in runs.items() for s in rows
             if m == "motif" and (s["counters"].get("updates") or 0) < args.min_updates]
    print(f"seeds: motif {[s['seed'] for s in runs['motif']]}, random {[s['seed'] for s in runs['random']]}")
    if short:
        print(f"not finished to {args.min_updates} updates: {', '.join(short)}")
    passed = bool(runs["motif"] and runs["random"]) and not short
    for name, get in metrics(args.interaction).items():
        cells = {}
        for method, rows in runs.items():
            values = np.array([get(s) for s in rows], float)
            cells[method] = interval(values) if len(values) else None
            per_seed = ", ".join(f"{v:.3f}" for v in values)
            if cells[method]:
                mean, low, high, kind = cells[method]
                print(f"{name}: {method} {mean:.3f} [{low:.3f}, {high:.3f}] ({kind}; seeds {per_seed})")
        holds = bool(cells["motif"] and cells["random"] and cells["motif"][1] > cells["random"][2])
        print(f"  -> motif above random without overlap: {'yes' if holds else 'NO'}")
        paired = paired_differences(runs, get)  # not the gate: the same seed's R_psi and D_init on both sides
        if paired:
            print("  motif - random per seed (same R_psi): " + ", ".join(f"s{seed} {d:+.3f}" for seed, d in paired))
        passed = passed and holds
    for method, rows in runs.items():  # gate a's whole-run clock (summaries since session 10 hold it)
        clocks = [(s["seed"], *((s.get("clock_s") or {}).get(k) for k in ("total", "per_update"))) for s in rows]
        parts = [f"s{seed} {total / 60:.1f} min" + (f" ({per:.2f} s/update)" if per else "") if total
                 else f"s{seed} -" for seed, total, per in clocks]
        print(f"clock ({method}): " + ", ".join(parts))
    print(f"gate c: {'holds' if passed else 'does not hold'}")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
