"""One prepared GPU benchmark: updates/s at tiny, S and M (fp32 / bf16, torch.compile off / on) and the env
steps/s of a short KeyRoom-S15 exploration at the paper's config (SENSEI, size S, train ratio 512).

    python benchmarks/gpu.py                 # on a GPU machine: one call, at most --budget seconds (480)
    python benchmarks/gpu.py --smoke         # on CPU in under a minute: debug sizes, a few steps, no compile

Everything runs in this process, in priority order: the eager updates, the exploration run, then
the compiled updates while the budget lasts (a compile that would not finish in time is skipped or
interrupted and reported as such). Each update is the one ``update_speed.py`` times (p2e with a task
policy, B16 x T64, 8 ensemble members, 7 actions, random 64x64 images); the exploration run is a
real ``sensei.run.TrainingRun`` (MiniHack env, replay writes and sampling, an untrained R_psi scoring
every step, logging, checkpoints) and reports the env steps/s after the prefill. Prints one line per
measurement and writes the results as JSON to ``--out``. Not run in CI.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from update_speed import NUM_ACTIONS, random_batch  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "gpu.json"
PAPER_ENV_STEPS_PER_S = 7.5  # SENSEI on one A100 at this config (paper)
TARGET_ENV_STEPS_PER_S = 30.0  # issue 11: on one H100


class BudgetExceeded(Exception):
    """The benchmark's time budget ran out inside a measurement."""


def _alarm(_signum, _frame):
    raise BudgetExceeded


def sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_updates(size: str, precision: str, compile_: bool, args: argparse.Namespace) -> dict:
    """Build the agent, run the warm-up (which compiles) and time updates for about ``args.seconds``."""
    import gymnasium as gym
    import numpy as np
    import torch

    from sensei.agent import Agent
    from sensei.agent.compiled import PIECES
    from sensei.config import load_config

    overrides = [f"agent.size={size}", f"agent.batch_size={args.batch_size}", f"agent.batch_length={args.batch_length}",
                 f"agent.ensemble_size={args.ensemble_size}", "behavior.name=p2e", "behavior.task_policy=true",
                 f"agent.device={args.device}", f"agent.precision={precision}",
                 f"agent.compile={str(compile_).lower()}"]
    if compile_:  # every piece, the actor-critic losses included (the CPU lesson: measure them all together)
        overrides.append(f"agent.compile_pieces=[{','.join(PIECES)}]")
    if args.smoke:  # one thread: a shared CPU's contention hurts 2 threads of tiny ops most
        overrides.append("agent.threads=1")
    cfg = load_config("debug" if args.smoke else "default", overrides)
    torch.manual_seed(0)
    obs_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)})
    agent = Agent(obs_space, gym.spaces.Discrete(NUM_ACTIONS), cfg)
    batch = random_batch(args.batch_size, args.batch_length, NUM_ACTIONS, 0)
    start = time.perf_counter()
    agent.train_step(batch)  # compiles (or loads the cached graphs) when compiling
    sync(agent.device)
    first_update_s = time.perf_counter() - start
    for _ in range(args.warmup - 1):
        agent.train_step(batch)
    sync(agent.device)
    warmup_s = time.perf_counter() - start
    iters, start = 0, time.perf_counter()
    while iters < args.min_iters or (time.perf_counter() - start < args.seconds and iters < args.max_iters):
        agent.train_step(batch)
        iters += 1
    sync(agent.device)
    elapsed = time.perf_counter() - start
    result = {"kind": "update", "size": size, "precision": precision, "compile": compile_, "iters": iters,
              "sec_per_update": elapsed / iters, "updates_per_sec": iters / elapsed, "warmup_s": warmup_s,
              "first_update_s": first_update_s, "compiled": list(agent.compiled)}
    if agent.device.type == "cuda":
        result["max_memory_gb"] = torch.cuda.max_memory_allocated(agent.device) / 2**30
        torch.cuda.reset_peak_memory_stats(agent.device)
    del agent
    if torch.cuda.is_available():
        torch.cuda.empty_cache()
    return result


def make_scorer(device: str):
    """An untrained R_psi (the paper's architecture) at the frames' size, built on the first call."""
    import numpy as np

    from sensei.motif.model import Architecture, RewardNet, raw_rewards

    state = {}

    def score(frames: np.ndarray, vector: np.ndarray | None) -> np.ndarray:
        if "net" not in state:
            arch = Architecture(input_size=tuple(frames.shape[1:3]),
                                vector_dim=0 if vector is None else int(vector.shape[-1]))
            state["net"] = RewardNet(arch).to(device)
        return raw_rewards(state["net"], frames, vector, device=device)

    return score


def explore_run(args: argparse.Namespace) -> dict:
    """A short SENSEI exploration of KeyRoom-S15 at the paper's config; env steps/s after the prefill."""
    import torch

    from sensei.config import load_config
    from sensei.run import TrainingRun
    from sensei.utils import resolve_device

    overrides = [f"env.id={args.env}", f"agent.device={args.device}", f"agent.precision={args.explore_precision}",
                 f"run.steps={args.explore_prefill + args.explore_steps}", f"run.prefill={args.explore_prefill}",
                 f"run.log_every={args.explore_log_every}", f"run.checkpoint_every={args.explore_steps}",
                 "run.progress=false"]
    if args.smoke:  # the debug preset's model and batch, few updates
        overrides += ["agent.size=debug", "agent.batch_size=4", "agent.batch_length=16", "agent.ensemble_size=4",
                      "agent.horizon=8", "agent.train_ratio=8", "agent.threads=1"]
    cfg = load_config("keyroom", overrides)
    device = str(resolve_device(args.device))
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "explore"
        start, start_cpu = time.perf_counter(), time.process_time()
        counters = TrainingRun(cfg, run_dir, kind="explore", scorer=make_scorer(device)).run()
        elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
        records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line]
    # Steady state: log intervals that start after the prefill (the first one after it includes the switch).
    steady = [r for r in records if r["env_steps"] - args.explore_log_every >= args.explore_prefill]
    fps = sum(r["fps"] for r in steady) / len(steady) if steady else None
    ups = sum(r["updates_per_s"] for r in steady) / len(steady) if steady else None
    del torch
    return {"kind": "explore", "env": args.env, "size": cfg.agent.size, "precision": args.explore_precision,
            "train_ratio": cfg.agent.train_ratio, "env_steps": counters["env_steps"], "updates": counters["updates"],
            "prefill": args.explore_prefill, "wall_s": elapsed, "cpu_s": cpu, "env_steps_per_sec": fps,
            "updates_per_sec": ups, "paper_env_steps_per_sec": PAPER_ENV_STEPS_PER_S,
            "target_env_steps_per_sec": TARGET_ENV_STEPS_PER_S}


def describe(result: dict) -> str:
    if "error" in result or "skipped" in result:
        what = result.get("error") or result["skipped"]
        label = " ".join(str(result[k]) for k in ("kind", "size", "precision") if result.get(k) is not None)
        return f"{label}: {'failed' if 'error' in result else 'skipped'} ({what})"
    if result["kind"] == "update":
        mode = "compile" if result["compile"] else "eager"
        return (f"update {result['size']:>5} {result['precision']} {mode:>7}: "
                f"{result['updates_per_sec']:7.2f} updates/s "
                f"({result['sec_per_update'] * 1e3:.1f} ms; first update {result['first_update_s']:.1f} s, "
                f"warm-up {result['warmup_s']:.1f} s)")
    fps = result["env_steps_per_sec"]
    return (f"explore {result['env']} size {result['size']} {result['precision']} "
            f"train ratio {result['train_ratio']:g}: "
            f"{'-' if fps is None else f'{fps:.1f}'} env steps/s after the prefill "
            f"(paper: {PAPER_ENV_STEPS_PER_S} on an A100, goal >= {TARGET_ENV_STEPS_PER_S:g}); "
            f"{result['updates']} updates in {result['wall_s']:.0f} s")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true",
                        help="CPU check of the script: debug size, tiny batches, short exploration, no compile")
    parser.add_argument("--device", default=None, help="default cuda (cpu with --smoke)")
    parser.add_argument("--sizes", default=None, help="comma-separated (default tiny,S,M; debug with --smoke)")
    parser.add_argument("--precisions", default="fp32,bf16")
    parser.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                        help="also time torch.compile'd updates (default: on, off with --smoke)")
    parser.add_argument("--budget", type=float, default=None,
                        help="seconds for everything (default 480; none with --smoke, which runs every step)")
    parser.add_argument("--compile-reserve", type=float, default=90.0,
                        help="a compiled measurement starts only with this many seconds of budget left")
    parser.add_argument("--warmup", type=int, default=None, help="untimed updates (default 3; 1 smoke)")
    parser.add_argument("--seconds", type=float, default=None, help="timing per measurement (default 6; 0 smoke)")
    parser.add_argument("--min-iters", type=int, default=None, help="timed updates at least (default 5; 1 smoke)")
    parser.add_argument("--max-iters", type=int, default=200)
    parser.add_argument("--batch-size", type=int, default=None, help="default 16 (4 smoke)")
    parser.add_argument("--batch-length", type=int, default=None, help="default 64 (16 smoke)")
    parser.add_argument("--ensemble-size", type=int, default=None, help="default 8 (4 smoke)")
    parser.add_argument("--env", default="minihack:KeyRoom-S15")
    parser.add_argument("--explore", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--explore-precision", default="bf16", choices=("fp32", "bf16"))
    parser.add_argument("--explore-prefill", type=int, default=None, help="random steps first (default 1024; 64 smoke)")
    parser.add_argument("--explore-steps", type=int, default=None,
                        help="steps after the prefill (default 2048; 48 smoke)")
    parser.add_argument("--explore-log-every", type=int, default=None, help="default 256 (16 smoke)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    smoke = args.smoke
    defaults = {"device": "cpu" if smoke else "cuda", "sizes": "debug" if smoke else "tiny,S,M",
                "compile": not smoke, "budget": float("inf") if smoke else 480.0, "warmup": 1 if smoke else 3,
                "seconds": 0.0 if smoke else 6.0, "min_iters": 1 if smoke else 5, "batch_size": 4 if smoke else 16,
                "batch_length": 16 if smoke else 64, "ensemble_size": 4 if smoke else 8,
                "explore_prefill": 64 if smoke else 1024, "explore_steps": 48 if smoke else 2048,
                "explore_log_every": 16 if smoke else 256}
    for key, value in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.size_list = [s for s in args.sizes.split(",") if s]
    args.precision_list = [p for p in args.precisions.split(",") if p]
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import torch

    started = time.monotonic()
    deadline = started + args.budget
    plan = [("update", size, precision, False) for size in args.size_list for precision in args.precision_list]
    if args.explore:
        plan.append(("explore", None, None, None))
    if args.compile:
        plan += [("update", size, precision, True) for precision in reversed(args.precision_list)
                 for size in args.size_list]
    device = torch.device(args.device)
    info = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "torch": torch.__version__,
            "device": torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu",
            "threads": torch.get_num_threads(), "smoke": args.smoke, "budget_s": args.budget}
    print(f"{info['device']}, torch {info['torch']}, budget {args.budget:.0f} s, load average "
          f"{os.getloadavg()[0]:.1f}", flush=True)
    signal.signal(signal.SIGALRM, _alarm)
    results = []
    for kind, size, precision, compile_ in plan:
        left = deadline - time.monotonic()
        entry = {"kind": kind, "size": size, "precision": precision, "compile": compile_}
        if left < (args.compile_reserve if compile_ else 1.0):
            result = {**entry, "skipped": f"budget: {max(left, 0):.0f} s left"}
        else:
            if left != float("inf"):
                signal.setitimer(signal.ITIMER_REAL, left)
            try:
                result = explore_run(args) if kind == "explore" else time_updates(size, precision, compile_, args)
            except BudgetExceeded:
                result = {**entry, "skipped": "budget ran out during the measurement"}
            except Exception as err:  # report and go on with the next measurement
                result = {**entry, "error": f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"}
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
        results.append(result)
        print(describe(result), flush=True)
    report = {"machine": info, "settings": {k: v for k, v in vars(args).items() if k != "out"}, "results": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(f"results written to {args.out} ({time.monotonic() - started:.0f} s)", flush=True)
    return 1 if any("error" in r for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
