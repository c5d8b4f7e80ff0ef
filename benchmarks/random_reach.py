"""What uniform random acting reaches in an env: episodes with each interaction per 1000 env steps.

Issue 32 asks whether ``random`` (and Plan2Explore) ever open KeyRoom-S15's door at the evidence preset's
64.5K steps per run; a ``random`` trial acts uniformly at random (its world model never acts), so its
interactions are those of this loop, at a fraction of the cost (no model, no replay). Each seed is one
``make_env(seed=...)`` run for ``--steps`` env steps, episodes counted as they end (as in a run's
``episodes.jsonl``).

    python benchmarks/random_reach.py minihack:KeyRoom-S15 --steps 64500 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import sys
import time


def random_run(env_id: str, seed: int, steps: int, obs: str) -> dict:
    """One seed: uniform random actions for ``steps`` env steps; episodes with each interaction."""
    from sensei.envs.base import make_env

    env = make_env(env_id, seed=seed, obs=obs)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    episodes, with_event, events = 0, {}, {}
    seen: set[str] = set()
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        for name, happened in info.get("interactions", {}).items():
            with_event.setdefault(name, 0)
            events.setdefault(name, 0)
            if happened:
                events[name] += 1
                seen.add(name)
        if terminated or truncated:
            episodes += 1
            for name in seen:
                with_event[name] += 1
            seen = set()
            env.reset()
    env.close()
    return {"episodes": episodes, "with_event": with_event, "events": events}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env")
    parser.add_argument("--steps", type=int, default=64500, help="env steps per seed (the evidence runs: 64500)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--obs", default="pixels")
    args = parser.parse_args(argv)
    per = 1000.0 / args.steps
    for seed in args.seeds:
        start = time.perf_counter()
        run = random_run(args.env, seed, args.steps, args.obs)
        cells = ", ".join(f"{name} {count} ({count * per:.3f}/1k steps; {run['events'][name]} events)"
                          for name, count in sorted(run["with_event"].items()))
        print(f"{args.env} seed {seed}: {run['episodes']} episodes in {args.steps} steps "
              f"({time.perf_counter() - start:.0f} s); episodes with {cells}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
