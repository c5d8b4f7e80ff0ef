"""Gate a of issue 31: the evidence preset's update beside cpu-task's, alternating in one process.

The machines here are VMs whose CPU time is partly stolen by neighbours (``st`` in top), so separate
processes timed minutes apart differ by +-30%. This builds each preset's p2e + task-policy agent (as
``update_speed.py --presets`` does, on ``--env``'s real spaces, each at its own batch) in one process and
times them in alternating blocks, so that every preset sees the same load; the table gives each one's
median and best block and the ratio of medians.

    python benchmarks/evidence_speed.py --presets cpu-task,cpu-evidence --precision auto --rounds 5
    python benchmarks/evidence_speed.py --set agent.batch_size=32     # both at the evidence preset's batch
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from update_speed import build_preset_agent, machine_info, random_batch  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="cpu-task,cpu-evidence")
    parser.add_argument("--precision", default="auto", help="one of auto, fp32, bf16 (every preset alike)")
    parser.add_argument("--env", default="minihack:KeyChest")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds")
    parser.add_argument("--block", type=int, default=3, help="timed updates per preset per round")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config change applied to every preset (e.g. agent.batch_size=32)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    agents = {}
    for preset in presets:
        agent, obs_space, actions = build_preset_agent(preset, args.env, args.precision, args.threads,
                                                       changes=args.set)
        batch = random_batch(agent.cfg.agent.batch_size, agent.cfg.agent.batch_length, actions, 0, obs_space)
        agent.train_step(batch)  # warm-up
        agents[preset] = (agent, batch)
    times: dict[str, list[float]] = {p: [] for p in presets}
    for _ in range(args.rounds):
        for preset, (agent, batch) in agents.items():
            start = time.perf_counter()
            for _ in range(args.block):
                agent.train_step(batch)
            times[preset].append((time.perf_counter() - start) / args.block)
    info = machine_info()
    print(f"machine: {info['cpu']}, native bf16: {info['cpu_bf16']}, {args.threads} threads, torch {info['torch']}"
          + (f"; every preset with {' '.join(args.set)}" if args.set else ""))
    print("| preset | precision (chosen) | batch | median s/update | best block s/update | blocks |")
    print("|---|---|---|---|---|---|")
    rows = {}
    for preset, (agent, _) in agents.items():
        a = agent.cfg.agent
        med, best = float(np.median(times[preset])), float(np.min(times[preset]))
        rows[preset] = {"median": med, "best": best, "blocks": times[preset], "precision": agent.precision.precision,
                        "batch": [a.batch_size, a.batch_length]}
        print(f"| {preset} | {args.precision} ({agent.precision.precision}) | B{a.batch_size} x T{a.batch_length} | "
              f"{med:.3f} | {best:.3f} | {', '.join(f'{t:.2f}' for t in times[preset])} |")
    if len(presets) == 2:
        a, b = presets
        print(f"{a} / {b}: {rows[a]['median'] / rows[b]['median']:.2f}x (medians), "
              f"{rows[a]['best'] / rows[b]['best']:.2f}x (best blocks)")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"machine": info, "settings": vars(args) | {"out": str(args.out)},
                                        "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
