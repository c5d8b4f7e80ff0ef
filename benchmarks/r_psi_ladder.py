"""Does R_psi rank states as its annotator did? Mean R_psi per rung of the oracle's ladder, and the rungs' counts.

The oracle scores a state by how far along the task's chain it is (``oracle_score``: for the MiniHack key tasks 0
nothing, 1 the key or the target in view, 2 holding the key, 3 holding it with the target in view, 4 next to the
target with it, ...). An R_psi distilled from oracle labels should rise with the rung; one whose D_init never held
a rung cannot know it (its pairs never showed it). For each reward model this prints the steps per rung of the
data it was trained on (``--dinit``) and R_psi's mean per rung over the frames of a run (``--run``: e.g. a random
run, which visits every rung), from every ``--every``-th replay chunk.

    python benchmarks/r_psi_ladder.py --motif SHARED/motif --dinit SHARED/collect --run EXPLORE/random-s0
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np


def rung_counts(run_dir: Path) -> Counter:
    """Steps per oracle rung over a run's replay."""
    from sensei.data import reader

    counts: Counter = Counter()
    for name in reader.chunk_names(run_dir):
        counts.update(np.round(reader.read_chunk(run_dir, name, keys=("oracle_score",)).values["oracle_score"])
                      .astype(int).tolist())
    return counts


def ladder(motif: Path, run_dir: Path, every: int) -> dict[int, tuple[float, int, float]]:
    """Per rung: R_psi's mean (raw) over the run's frames of that rung, how many frames, and their standard
    deviation (how far R_psi tells apart states the oracle ties: what a policy following it can settle on)."""
    from sensei.data import reader
    from sensei.motif.model import load_reward_model

    model = load_reward_model(motif, device="cpu")
    view = model.metadata.get("train_view", "main")
    scores: dict[int, list[float]] = {}
    for name in reader.chunk_names(run_dir)[::every]:
        block = reader.read_chunk(run_dir, name, keys=("oracle_score", "vector"), views=(view,))
        kept = block.kept(view)
        frames = [f for f in block.frames[view] if f is not None]
        if not frames:
            continue
        vector = block.values["vector"][kept] if "vector" in block.values else None
        values = model.score(np.stack(frames), vector, normalize=False)
        for rung, value in zip(np.round(block.values["oracle_score"][kept]).astype(int).tolist(), values.tolist()):
            scores.setdefault(rung, []).append(value)
    return {rung: (float(np.mean(v)), len(v), float(np.std(v))) for rung, v in sorted(scores.items())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motif", type=Path, nargs="+", required=True, help="reward model folder(s)")
    parser.add_argument("--dinit", type=Path, nargs="*", default=[], help="each model's D_init (collect) folder")
    parser.add_argument("--run", type=Path, nargs="+", required=True, help="a run per model whose frames are scored")
    parser.add_argument("--every", type=int, default=4, help="score every N-th replay chunk")
    args = parser.parse_args(argv)
    for k, motif in enumerate(args.motif):
        run = args.run[min(k, len(args.run) - 1)]
        if k < len(args.dinit):
            counts = rung_counts(args.dinit[k])
            print(f"{motif}: D_init steps per rung: " + ", ".join(f"{r}: {n}" for r, n in sorted(counts.items())))
        rungs = ladder(motif, run, args.every)
        print(f"{motif}: R_psi per rung over {run.name}'s frames: "
              + ", ".join(f"{r}: {mean:.2f} (sd {sd:.2f}, n={n})" for r, (mean, n, sd) in rungs.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
