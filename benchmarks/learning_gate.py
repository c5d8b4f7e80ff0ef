"""The evidence preset's learning gate (issue 31, gate b): does DreamerV3 solve a MiniGrid task from scratch?

For each run folder (``sensei train --behavior dreamer --preset cpu-evidence --set run.eval_every=...``) it
reads the evaluation records of ``metrics.jsonl`` and compares each mean eval return with the optimum of the
same eval episodes: MiniGrid's return is ``1 - 0.9 * steps / max_steps`` on success, so the optimum of an
episode is that of its shortest solution, found here by breadth-first search over the env's own dynamics
(copies of the MiniGrid env, so any task works). The gate holds for a run when some evaluation within
``--max-updates`` reaches ``--fraction`` (0.9) of the optimum.

    python benchmarks/learning_gate.py RUN [RUN ...] [--max-updates 3000] [--json out.json]

The eval episodes are the trainer's: seeds ``10000 + k`` for k < ``run.eval_episodes``. They act with
``run.eval_actions`` (the task policy's mode by default; DreamerV3's own eval samples it). Beside them, for
runs whose acting policy is the task policy (``--behavior dreamer``), the sampled policy's training
episodes: the mean return and the share that reach the goal over the last ``--window`` episodes up to
the budget, against the mean optimum of the eval episodes (training layouts are drawn unseeded, so
their own optimum is not known; in DoorKey-5x5 the layouts' optima differ by a few hundredths).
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


def training_window(records: list[dict], episodes: list[dict], max_updates: int, window: int) -> dict | None:
    """The last ``window`` training episodes finished by ``max_updates`` updates: mean return, share with a
    positive return (MiniGrid: the goal reached), and where they end (env steps, updates)."""
    steps_at = [(r["updates"], r["env_steps"]) for r in records if "updates" in r and "eval/return" not in r]
    within = [u_s[1] for u_s in steps_at if u_s[0] <= max_updates]
    if not within or not episodes:
        return None
    last_step = max(within)
    done = [e for e in episodes if e["env_steps"] <= last_step][-window:]
    if not done:
        return None
    return {"episodes": len(done), "mean_return": sum(e["return"] for e in done) / len(done),
            "success": sum(e["return"] > 0 for e in done) / len(done), "env_steps": last_step,
            "updates": max(u for u, s in steps_at if s == last_step)}


def check_run(run_dir: Path, max_updates: int, fraction: float, window: int = 20) -> dict:
    """The gate for one run folder: its eval curve, the optimum, and the first update that reaches the bar."""
    from sensei.config.serialize import read_config

    cfg = read_config(run_dir / "config.yaml")
    best, lengths = optimum(cfg.env.id, cfg.run.eval_episodes, cfg.env.max_steps)
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    evals = [r for r in records if "eval/return" in r]
    bar = fraction * best
    reached = next((r for r in evals if r["eval/return"] >= bar and r.get("updates", 0) <= max_updates), None)
    episodes_file = run_dir / "episodes.jsonl"
    episodes = ([json.loads(line) for line in episodes_file.read_text().splitlines() if line.strip()]
                if episodes_file.exists() else [])
    train = training_window(records, episodes, max_updates, window) if cfg.behavior.name == "dreamer" else None
    return {"run": str(run_dir), "env": cfg.env.id, "seed": cfg.run.seed, "optimum": best,
            "optimal_lengths": lengths, "bar": bar,
            "curve": [(r["env_steps"], r.get("updates"), r["eval/return"], r["eval/length"]) for r in evals],
            "solved_at_updates": None if reached is None else reached.get("updates"),
            "solved_at_steps": None if reached is None else reached["env_steps"],
            "passed": reached is not None, "eval_actions": cfg.run.eval_actions, "training": train}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders of dreamer runs with evaluations")
    parser.add_argument("--max-updates", type=int, default=3000, help="the gate's budget of updates")
    parser.add_argument("--fraction", type=float, default=0.9, help="share of the optimal return to reach")
    parser.add_argument("--window", type=int, default=20, help="training episodes in the sampled policy's window")
    parser.add_argument("--json", type=Path, default=None, help="write the results here too")
    args = parser.parse_args(argv)
    results = [check_run(run, args.max_updates, args.fraction, args.window) for run in args.runs]
    for r in results:
        status = (f"solved at {r['solved_at_updates']} updates ({r['solved_at_steps']} steps)" if r["passed"]
                  else "NOT solved")
        last = r["curve"][-1] if r["curve"] else None
        print(f"{r['env']} seed {r['seed']}: optimum {r['optimum']:.3f} (shortest {r['optimal_lengths']}), "
              f"bar {r['bar']:.3f}: {status} (eval actions: {r['eval_actions']}); last eval {last}")
        if r["training"]:
            t = r["training"]
            share = t["mean_return"] / r["optimum"]
            print(f"  sampled task policy, last {t['episodes']} training episodes by {t['updates']} updates "
                  f"({t['env_steps']} steps): mean return {t['mean_return']:.3f} = {share:.2f} of the optimum, "
                  f"goal reached in {100 * t['success']:.0f}%")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0 if all(r["passed"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
