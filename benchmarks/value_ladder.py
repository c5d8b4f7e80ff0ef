"""Does an explored run's policy know what its R_psi is worth? Its critics and heads per rung of the oracle's ladder.

``r_psi_ladder.py`` asks whether R_psi ranks the oracle's rungs in order; this asks the next question, for a
trained exploration run: filtered through the run's own world model (its posterior over each stored episode),
what do the run's r_sem head, its exploration critic (the value of each source) and its actor's entropy say per
rung (0 nothing, 1 the key or the target in view, 2 holding the key, ...)? A policy that settles on a low rung
while its critic values a higher one far above it has a credit-assignment problem (the value is known, the way
there is not); one whose critic rates the rungs alike never learned what the higher rung is worth.

    python benchmarks/value_ladder.py RUN [RUN ...] [--episodes 20]

Prints per run and rung: steps, stored r_sem (what R_psi gave), the r_sem head's prediction, each critic's
value and the actor's entropy, over the run's last ``--episodes`` stored episodes (1 thread, no_grad).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def run_ladder(run_dir: Path, episodes: int, by: str = "oracle_score") -> dict[int, dict[str, float]]:
    """Per oracle rung (or rounded value of the stored step key ``by``, e.g. ``oracle/dist_to_key``): steps and the
    means of the stored r_sem, the head's r_sem and each critic's value."""
    import torch

    from sensei.data import reader
    from sensei.trained import agent_from

    torch.set_num_threads(1)
    trained = agent_from(run_dir, device="cpu")
    agent, wm = trained.agent, trained.agent.world_model
    ac = agent.expl_ac if agent.expl_ac is not None else agent.task_ac
    keys = (wm.obs_key, "action", "is_first", by, "r_sem", *(("vector",) if wm.vector_dim else ()))
    stored = list(reader.iter_episodes(run_dir, keys))[-episodes:]
    rows: dict[int, dict[str, list[float]]] = {}
    with torch.no_grad():
        for episode in stored:
            values = episode.values
            data = {key: torch.as_tensor(values[key]).unsqueeze(0) for key in keys if key in values}
            embed = wm.embed(data)
            deter, stoch, _ = wm.rssm.observe(embed, data["action"].float(), data["is_first"].bool())
            feat = wm.feat(deter, stoch)[0]  # (T, F)
            columns: dict[str, np.ndarray] = {}
            if "r_sem" in wm.heads:
                columns["head r_sem"] = wm.predict("r_sem", feat).float().numpy()
            if "r_sem" in values:
                columns["stored r_sem"] = values["r_sem"].astype(np.float64)
            if ac is not None:
                for source, critic in ac.critics.items():
                    columns[f"V {source}"] = ac.twohot.decode(critic(feat)).float().numpy()
                _, entropy = ac.actor.log_prob_entropy(feat, torch.zeros(len(feat), agent.action_dim))
                columns["entropy"] = entropy.float().numpy()
            for t, rung in enumerate(np.round(values[by]).astype(int).tolist()):
                row = rows.setdefault(rung, {})
                for name, column in columns.items():
                    row.setdefault(name, []).append(float(column[t]))
    return {rung: {"steps": float(len(next(iter(row.values())))), **{k: float(np.mean(v)) for k, v in row.items()}}
            for rung, row in sorted(rows.items())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="exploration run folder(s) (with checkpoints/)")
    parser.add_argument("--episodes", type=int, default=20, help="the last N stored episodes of each run")
    parser.add_argument("--by", default="oracle_score",
                        help="group steps by this stored key's rounded value instead of the oracle's rung "
                             "(e.g. oracle/dist_to_key: shortest-path steps to the key, 0 once it is held)")
    args = parser.parse_args(argv)
    for run in args.runs:
        table = run_ladder(run, args.episodes, args.by)
        names = sorted({name for row in table.values() for name in row if name != "steps"})
        print(f"\n{run}")
        print(f"| {'rung' if args.by == 'oracle_score' else args.by} | steps | " + " | ".join(names) + " |")
        print("|---|---|" + "---|" * len(names))
        for rung, row in table.items():
            print(f"| {rung} | {row['steps']:.0f} | " + " | ".join(f"{row.get(n, float('nan')):.2f}" for n in names)
                  + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
