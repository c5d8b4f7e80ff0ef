"""How much of a real training run is the train step: a short training run with every stage timed.

Runs ``sensei explore``'s loop (``sensei.run.TrainingRun`` / ``Trainer``: envs, R_psi scoring of every step, replay
writes and sampling, the acting policy, logging, checkpoints) with an untrained R_psi of the
paper's architecture, and times each stage by wrapping its method from here (the run code is
unchanged). Reports wall and CPU seconds (``time.process_time``: all threads of this process,
fairer than wall time when other processes share the cores) per stage, and the share of the run
spent outside ``Agent.train_step`` (issue 11's target: <= 10%).

    python benchmarks/run_overhead.py --preset tiny --env minigrid:DoorKey-8x8 --steps 600 --prefill 256 \\
        --set agent.train_ratio=32 --set agent.threads=2
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import resource
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


STAGES = {  # (module, class, method) -> label
    ("sensei.agent.agent", "Agent", "train_step"): "train step",
    ("sensei.agent.agent", "Agent", "act"): "acting (policy forward)",
    ("sensei.data.replay", "Replay", "sample"): "replay sampling",
    ("sensei.data.replay", "Replay", "add"): "replay writes",
    ("sensei.data.replay", "Replay", "flush"): "replay flush",
    ("sensei.envs.vector", "VectorEnv", "step"): "env steps",
    ("sensei.envs.vector", "VectorEnv", "reset_one"): "env resets",
    ("sensei.trained", "FrameScorer", "__call__"): "R_psi scoring",
    ("sensei.run", "Trainer", "_save_checkpoint"): "checkpoints",
    ("sensei.run", "Trainer", "_evaluate"): "evaluation",
    ("sensei.utils", "JsonlWriter", "write"): "metrics logging",
}


def instrument() -> dict[str, list[float]]:
    """Wrap each stage's method at class level; returns {label: [wall s, cpu s, calls]} filled as they run."""
    import importlib

    totals: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0])
    depth = {"n": 0}  # nested stages (flush inside a checkpoint) count only in the outer one

    for (module_name, class_name, method_name), label in STAGES.items():
        cls = getattr(importlib.import_module(module_name), class_name)
        method = getattr(cls, method_name)

        def wrapped(*args, __method=method, __label=label, **kwargs):
            if depth["n"]:
                return __method(*args, **kwargs)
            depth["n"] += 1
            start, start_cpu = time.perf_counter(), time.process_time()
            try:
                return __method(*args, **kwargs)
            finally:
                depth["n"] -= 1
                entry = totals[__label]
                entry[0] += time.perf_counter() - start
                entry[1] += time.process_time() - start_cpu
                entry[2] += 1

        setattr(cls, method_name, functools.wraps(method)(wrapped))
    return totals


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--env", default="minigrid:DoorKey-8x8")
    parser.add_argument("--behavior", default="sensei", help="sensei scores every step with R_psi")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--prefill", type=int, default=256)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "run_overhead.json")
    args = parser.parse_args(argv)

    from gpu import make_scorer
    from sensei.config import load_config
    from sensei.run import TrainingRun
    from sensei.utils import resolve_device

    totals = instrument()
    cfg = load_config(args.preset, [f"env.id={args.env}", f"behavior.name={args.behavior}", f"run.steps={args.steps}",
                                    f"run.prefill={args.prefill}", "run.progress=false", *args.set])
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        start, start_cpu = time.perf_counter(), time.process_time()
        counters = TrainingRun(cfg, Path(tmp) / "run", kind="explore",
                               scorer=make_scorer(str(resolve_device(cfg.agent.device)))).run()
        wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    train_wall, train_cpu, updates = totals["train step"]
    print(f"{args.preset} {args.env} {args.behavior}: {counters['env_steps']} env steps, "
          f"{counters['updates']} updates, "
          f"{wall:.1f} s wall, {cpu:.1f} s CPU; load average {load_start:.1f} -> {os.getloadavg()[0]:.1f}")
    print(f"{'stage':<26} {'wall s':>8} {'cpu s':>8} {'cpu %':>6} {'calls':>6}")
    for label, (stage_wall, stage_cpu, calls) in sorted(totals.items(), key=lambda kv: -kv[1][1]):
        print(f"{label:<26} {stage_wall:8.2f} {stage_cpu:8.2f} {stage_cpu / cpu:6.1%} {calls:6d}")
    rest_wall, rest_cpu = wall - sum(t[0] for t in totals.values()), cpu - sum(t[1] for t in totals.values())
    print(f"{'(loop, untimed rest)':<26} {rest_wall:8.2f} {rest_cpu:8.2f} {rest_cpu / cpu:6.1%}")
    # Overhead over the training phase only: the prefill's random steps have no updates to compare with.
    outside_cpu = (cpu - train_cpu) / cpu
    print(f"outside the train step: {outside_cpu:.1%} of CPU time, {(wall - train_wall) / wall:.1%} of wall time "
          f"(whole run, prefill included; {train_cpu / max(updates, 1):.2f} s CPU per update)")
    report = {"settings": vars(args) | {"out": str(args.out)}, "counters": counters, "wall_s": wall, "cpu_s": cpu,
              "stages": {k: {"wall_s": v[0], "cpu_s": v[1], "calls": v[2]} for k, v in totals.items()},
              "outside_train_step_cpu_fraction": outside_cpu, "loadavg": [load_start, os.getloadavg()[0]],
              "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
