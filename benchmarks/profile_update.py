"""Where one agent update spends its time: torch.profiler over a few ``train_step`` calls.

The same agent and random batch as ``update_speed.py`` (p2e with a task policy, B16 x T64,
8 members). Prints the process's wall and CPU time per update, a breakdown by phase (world
model forward/backward, ensemble, imagination, actor-critic updates: the methods are wrapped in
``record_function`` from here, the agent code is unchanged) and the ops with the most self CPU time.

    python benchmarks/profile_update.py --size tiny --precision bf16 --threads 2 --iters 2 [--trace out.json]
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from update_speed import NUM_ACTIONS, PRECISIONS, SIZES, random_batch  # noqa: E402

PHASES = {  # (attribute path from the agent, label)
    ("world_model", "loss"): "world model forward",
    ("ensemble", "loss"): "ensemble forward",
    ("imagine",): "imagination rollout",
    ("imagined_rewards",): "imagined rewards",
    ("expl_ac", "returns"): "critics + lambda-returns (expl)",
    ("task_ac", "returns"): "critics + lambda-returns (task)",
    ("expl_ac", "update"): "actor-critic update (expl)",
    ("task_ac", "update"): "actor-critic update (task)",
    ("wm_opt", "step"): "optimizer step (world model)",
    ("ensemble_opt", "step"): "optimizer step (ensemble)",
}


def wrap_phases(agent) -> None:
    """Wrap each phase's method on its instance in a ``record_function`` region named after it."""
    from torch.profiler import record_function

    for path, label in PHASES.items():
        owner = agent
        for name in path[:-1]:
            owner = getattr(owner, name, None)
        if owner is None or not hasattr(owner, path[-1]):
            continue
        method = getattr(owner, path[-1])

        def wrapped(*args, __method=method, __label=label, **kwargs):
            with record_function(f"phase: {__label}"):
                return __method(*args, **kwargs)

        setattr(owner, path[-1], functools.wraps(method)(wrapped))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=SIZES, default="tiny")
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--iters", type=int, default=1, help="profiled updates")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--batch-length", type=int, default=64)
    parser.add_argument("--ensemble-size", type=int, default=8)
    parser.add_argument("--rows", type=int, default=30, help="ops listed")
    parser.add_argument("--shapes", action="store_true", help="group the op table by input shapes")
    parser.add_argument("--trace", type=Path, help="also write a Chrome trace (chrome://tracing, perfetto)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="extra config overrides")
    args = parser.parse_args(argv)

    import gymnasium as gym
    import numpy as np
    import torch
    from torch.profiler import ProfilerActivity, profile

    from sensei.agent import Agent
    from sensei.config import load_config

    cfg = load_config("default", [
        f"agent.size={args.size}", f"agent.batch_size={args.batch_size}", f"agent.batch_length={args.batch_length}",
        f"agent.ensemble_size={args.ensemble_size}", "behavior.name=p2e", "behavior.task_policy=true",
        f"agent.threads={args.threads}", "agent.device=cpu", f"agent.precision={args.precision}", *args.set])
    torch.manual_seed(0)
    obs_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)})
    agent = Agent(obs_space, gym.spaces.Discrete(NUM_ACTIONS), cfg)
    batch = random_batch(args.batch_size, args.batch_length, NUM_ACTIONS, 0)
    for _ in range(args.warmup):
        agent.train_step(batch)
    wrap_phases(agent)
    start, start_cpu = time.perf_counter(), time.process_time()
    with profile(activities=[ProfilerActivity.CPU], record_shapes=args.shapes) as prof:
        for _ in range(args.iters):
            agent.train_step(batch)
    wall, cpu = (time.perf_counter() - start) / args.iters, (time.process_time() - start_cpu) / args.iters
    print(f"{args.size} {args.precision}, {torch.get_num_threads()} threads: {wall:.2f} s wall, {cpu:.2f} s CPU "
          f"per update (profiled, so slower than update_speed.py); load average {__import__('os').getloadavg()[0]:.1f}")

    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    print("\nphases (CPU total, all nested ops; backward runs outside them):")
    for event in sorted((e for e in events if e.key.startswith("phase: ")), key=lambda e: -e.cpu_time_total):
        print(f"  {event.key[7:]:<36} {event.cpu_time_total / 1e6 / args.iters:7.2f} s  "
              f"{event.cpu_time_total / total:6.1%}")
    backward = sum(e.self_cpu_time_total for e in events if "Backward" in e.key or "backward" in e.key)
    print(f"  {'(autograd backward ops, self)':<36} {backward / 1e6 / args.iters:7.2f} s  {backward / total:6.1%}")
    table = (prof.key_averages(group_by_input_shape=True) if args.shapes else events)
    print(table.table(sort_by="self_cpu_time_total", row_limit=args.rows, max_name_column_width=60,
                      max_shapes_column_width=80))
    if args.trace:
        prof.export_chrome_trace(str(args.trace))
        print(f"trace written to {args.trace}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
