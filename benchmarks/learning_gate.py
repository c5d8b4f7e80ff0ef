"""The evidence preset's learning gate (issue 31, gate b): does DreamerV3 solve a MiniGrid task from scratch?

For each run folder (``sensei train --behavior dreamer --preset cpu-evidence --set run.eval_every=...``) it
reads the evaluation records of ``metrics.jsonl`` and compares each mean eval return with the optimum of the
same eval episodes: MiniGrid's return is ``1 - 0.9 * steps / max_steps`` on success, so the optimum of an
episode is that of its shortest solution, found here by breadth-first search over the env's own dynamics
(copies of the MiniGrid env, so any task works). The gate holds for a run when some evaluation within
``--max-updates`` reaches ``--fraction`` (0.9) of the optimum.

    python benchmarks/learning_gate.py RUN [RUN ...] [--max-updates 3000] [--json out.json]

The eval episodes are the trainer's: seeds ``10000 + k`` for k < ``run.eval_episodes``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from collections import deque
from pathlib import Path

EVAL_SEED = 10_000  # sensei.run.Trainer._evaluate's first eval seed


def shortest_solution(env_id: str, seed: int, max_steps: int | None) -> int | None:
    """Steps of the shortest successful episode of ``env_id`` reset with ``seed`` (None: unsolvable in time)."""
    from sensei.envs.base import make_env

    env = make_env(env_id, max_steps=max_steps)
    env.reset(seed=seed)
    start = env.grid_env
    limit = start.max_steps

    def key(grid_env) -> tuple:
        carrying = grid_env.carrying.encode() if grid_env.carrying is not None else None
        return (tuple(grid_env.agent_pos), grid_env.agent_dir, carrying, grid_env.grid.encode().tobytes())

    seen, queue = {key(start)}, deque([(start, 0)])
    while queue:
        state, depth = queue.popleft()
        if depth >= limit:
            continue
        for action in range(env.action_space.n):
            child = copy.deepcopy(state)
            _, reward, terminated, truncated, _ = child.step(action)
            if terminated and reward > 0:
                return depth + 1
            if terminated or truncated:
                continue
            k = key(child)
            if k not in seen:
                seen.add(k)
                queue.append((child, depth + 1))
    return None


def optimum(env_id: str, episodes: int, max_steps: int | None) -> tuple[float, list[int | None]]:
    """Mean optimal return of the trainer's ``episodes`` eval episodes, and each one's shortest solution."""
    from sensei.envs.base import make_env

    limit = make_env(env_id, max_steps=max_steps).max_steps
    lengths = [shortest_solution(env_id, EVAL_SEED + k, max_steps) for k in range(episodes)]
    returns = [0.0 if n is None else 1.0 - 0.9 * n / limit for n in lengths]
    return sum(returns) / len(returns), lengths


def check_run(run_dir: Path, max_updates: int, fraction: float) -> dict:
    """The gate for one run folder: its eval curve, the optimum, and the first update that reaches the bar."""
    from sensei.config.serialize import read_config

    cfg = read_config(run_dir / "config.yaml")
    best, lengths = optimum(cfg.env.id, cfg.run.eval_episodes, cfg.env.max_steps)
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    evals = [r for r in records if "eval/return" in r]
    bar = fraction * best
    reached = next((r for r in evals if r["eval/return"] >= bar and r.get("updates", 0) <= max_updates), None)
    return {"run": str(run_dir), "env": cfg.env.id, "seed": cfg.run.seed, "optimum": best,
            "optimal_lengths": lengths, "bar": bar,
            "curve": [(r["env_steps"], r.get("updates"), r["eval/return"], r["eval/length"]) for r in evals],
            "solved_at_updates": None if reached is None else reached.get("updates"),
            "solved_at_steps": None if reached is None else reached["env_steps"],
            "passed": reached is not None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders of dreamer runs with evaluations")
    parser.add_argument("--max-updates", type=int, default=3000, help="the gate's budget of updates")
    parser.add_argument("--fraction", type=float, default=0.9, help="share of the optimal return to reach")
    parser.add_argument("--json", type=Path, default=None, help="write the results here too")
    args = parser.parse_args(argv)
    results = [check_run(run, args.max_updates, args.fraction) for run in args.runs]
    for r in results:
        status = (f"solved at {r['solved_at_updates']} updates ({r['solved_at_steps']} steps)" if r["passed"]
                  else "NOT solved")
        last = r["curve"][-1] if r["curve"] else None
        print(f"{r['env']} seed {r['seed']}: optimum {r['optimum']:.3f} (shortest {r['optimal_lengths']}), "
              f"bar {r['bar']:.3f}: {status}; last eval {last}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0 if all(r["passed"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
