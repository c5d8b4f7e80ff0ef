"""Updates per second of sensei's agent vs sheeprl's p2e_dv3, side by side, on CPU.

One update = world model + 8-member ensemble + exploration actor-critic + task actor-critic on a
random B16 x T64 batch of 64x64 images with 7 discrete actions, at matched model sizes. Each
measurement runs in a fresh subprocess so that its peak RSS belongs to one implementation; the
sheeprl side runs ``benchmarks/sheeprl_p2e_update.py`` with the sheeprl venv's python.

    python benchmarks/update_speed.py --sizes tiny,S --precision fp32,bf16 --threads 2 --warmup 1 --iters 3

Besides the time, each side reports the GFLOP of one update (torch's FlopCounterMode, counted on
the first warm-up update) and the GFLOP/s it achieves, next to the machine's matmul peak in fp32
and bf16 measured in the same run (a 2048^3 matmul, best of several, with the same threads).

``--compile off,on`` also times ours with ``agent.compile`` (``--compile-pieces``, default the config's):
a first start with an empty inductor cache, then a resumed start reading the cache the first one
left, each a fresh process; the first update's time (compiling included) is in the table.

``--presets cpu-task,cpu-evidence`` times whole presets instead of sizes, each on the real spaces of ``--env``
(default ``minihack:KeyChest``; symbolic cells where the preset sets ``env.obs=symbolic``) at the preset's
own batch and sizes, side by side in one run (sheeprl is not run for preset rows):

    python benchmarks/update_speed.py --presets cpu-task,cpu-evidence --precision auto,fp32,bf16 --iters 10

Prints a table and writes the results as JSON to ``--out``. Targets (SPEC.md, issue 11): fp32 ours
>= 3x sheeprl's updates/s at tiny and >= 1.5x at S; bf16 ours >= 8x sheeprl's bf16-mixed at tiny.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHEEPRL_SCRIPT = HERE / "sheeprl_p2e_update.py"
DEFAULT_SHEEPRL_PYTHON = "/work/sheeprl-venv/bin/python"
DEFAULT_OUT = HERE / "results" / "update_speed.json"
SIZES = ("debug", "tiny", "S", "M", "L")
PRECISIONS = ("fp32", "bf16", "auto")  # auto: what agent.precision=auto picks on this machine (ours; sheeprl: fp32)
# (precision, size) -> ours / sheeprl updates/s to reach: SPEC.md "The number to beat", issue 11.
TARGET_RATIO = {("fp32", "tiny"): 3.0, ("fp32", "S"): 1.5, ("bf16", "tiny"): 8.0}
NUM_ACTIONS = 7  # MiniGrid's action space
PEAK_SIZE = 2048  # side of the square matmul that measures the peak


def matmul_peak(dtype_name: str, size: int = PEAK_SIZE, seconds: float = 1.0) -> float:
    """Best GFLOP/s of a ``size``^3 matmul in ``dtype_name`` (fp32 | bf16) over about ``seconds``."""
    import torch

    dtype = {"fp32": torch.float32, "bf16": torch.bfloat16}[dtype_name]
    a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
    out = torch.empty(size, size, dtype=dtype)
    torch.mm(a, b, out=out)  # warm-up: thread pool, oneDNN/MKL kernel selection
    best, deadline = float("inf"), time.perf_counter() + seconds
    while time.perf_counter() < deadline or best == float("inf"):
        start = time.perf_counter()
        torch.mm(a, b, out=out)
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def measure_peak(threads: int) -> dict:
    """The matmul peak of this machine at ``threads`` threads, fp32 and bf16 (GFLOP/s)."""
    import torch

    torch.set_num_threads(threads)
    return {"impl": "peak", "threads": threads, "size": PEAK_SIZE,
            **{f"{name}_gflops": matmul_peak(name) for name in ("fp32", "bf16")}}


def counted_update(update) -> float:
    """Run ``update()`` once under FlopCounterMode and return its GFLOP (matmuls, convolutions, backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        update()
    return counter.get_total_flops() / 1e9


def random_batch(batch_size: int, batch_length: int, num_actions: int, seed: int, obs_space=None) -> dict:
    """A train batch in the layout Agent.train_step documents: (B, T) CPU tensors (with the ``cells``,
    ``vector`` and ``r_sem`` of ``obs_space`` when one is given)."""
    import torch

    gen = torch.Generator().manual_seed(seed)
    B, T = batch_size, batch_length
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    action_index = torch.randint(num_actions, (B, T), generator=gen)
    action = torch.nn.functional.one_hot(action_index, num_actions).float()  # (B, T, A)
    action[is_first] = 0.0  # the action before an episode's first observation does not exist
    batch = {
        "image": torch.randint(0, 256, (B, T, 64, 64, 3), dtype=torch.uint8, generator=gen),
        "action": action,
        "reward": torch.randn(B, T, generator=gen),
        "is_first": is_first,
        "is_terminal": torch.zeros(B, T, dtype=torch.bool),
        "r_sem": torch.randn(B, T, generator=gen),
    }
    spaces = obs_space.spaces if obs_space is not None else {}
    if "cells" in spaces:
        vocab = int(spaces["cells"].high.max()) + 1
        batch["cells"] = torch.randint(0, vocab, (B, T, *spaces["cells"].shape), dtype=torch.uint8, generator=gen)
    if "vector" in spaces:
        batch["vector"] = torch.randint(0, 2, (B, T, *spaces["vector"].shape), generator=gen).float()
    return batch


def build_preset_agent(preset: str, env_id: str, precision: str, threads: int | None = None, seed: int = 0,
                       changes: list[str] | None = None):
    """sensei's p2e agent with a task policy as the preset ``preset`` configures it (then ``changes``,
    ``key=value`` texts), on ``env_id``'s spaces."""
    import torch

    from sensei.agent import Agent
    from sensei.config import load_config
    from sensei.envs.base import make_env

    overrides = [f"env.id={env_id}", "behavior.name=p2e", "behavior.task_policy=true", "agent.device=cpu",
                 f"agent.precision={precision}"]
    if threads is not None:
        overrides.append(f"agent.threads={threads}")
    cfg = load_config(preset, [*overrides, *(changes or [])])
    env = make_env(env_id, obs=cfg.env.obs, max_steps=cfg.env.max_steps)
    torch.manual_seed(seed)
    agent = Agent(env.observation_space, env.action_space, cfg)
    return agent, env.observation_space, int(env.action_space.n)


def build_agent(size: str, precision: str, batch_size: int, batch_length: int, ensemble_size: int = 8,
                threads: int | None = None, channels_last: bool | None = None, seed: int = 0,
                compile_cache: str | None = None, compile_pieces: str | None = None):
    """sensei's p2e agent with a task policy (as sheeprl's p2e trains one) on 64x64 images, on the CPU;
    compiled (``agent.compile``) with its inductor cache in ``compile_cache`` when that is given."""
    import gymnasium as gym
    import numpy as np
    import torch

    from sensei.agent import Agent
    from sensei.config import load_config

    overrides = [
        f"agent.size={size}",
        f"agent.batch_size={batch_size}",
        f"agent.batch_length={batch_length}",
        f"agent.ensemble_size={ensemble_size}",
        "behavior.name=p2e",
        "behavior.task_policy=true",
        "agent.device=cpu",
        f"agent.precision={precision}",
    ]
    if threads is not None:
        overrides.append(f"agent.threads={threads}")
    if channels_last is not None:
        overrides.append(f"agent.channels_last={str(channels_last).lower()}")
    if compile_cache is not None:
        overrides += ["agent.compile=true", f"agent.compile_cache={compile_cache}"]
        if compile_pieces:
            overrides.append(f"agent.compile_pieces=[{compile_pieces}]")
    cfg = load_config("default", overrides)
    torch.manual_seed(seed)
    obs_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)})
    return Agent(obs_space, gym.spaces.Discrete(NUM_ACTIONS), cfg)


def measure_ours(size: str, threads: int, warmup: int, iters: int, precision: str, channels_last: bool | None,
                 batch_size: int, batch_length: int, ensemble_size: int, seed: int, count_flops: bool,
                 compile_cache: str | None = None, compile_pieces: str | None = None, preset: str | None = None,
                 env_id: str = "minihack:KeyChest") -> dict:
    """Build sensei's p2e agent (:func:`build_agent`, or :func:`build_preset_agent` for a ``preset``) and time
    train_step (the first update apart: with ``compile_cache`` it compiles, or loads the compiled graphs)."""
    import torch

    if preset is not None:
        agent, obs_space, actions = build_preset_agent(preset, env_id, precision, threads, seed)
        size, batch_size, batch_length = agent.cfg.agent.size, agent.cfg.agent.batch_size, agent.cfg.agent.batch_length
        ensemble_size = agent.cfg.agent.ensemble_size
        batch = random_batch(batch_size, batch_length, actions, seed, obs_space)
    else:
        agent = build_agent(size, precision, batch_size, batch_length, ensemble_size, threads, channels_last, seed,
                            compile_cache, compile_pieces)
        batch = random_batch(batch_size, batch_length, NUM_ACTIONS, seed)
    cfg = agent.cfg
    start = time.perf_counter()
    agent.train_step(batch)
    first_update = time.perf_counter() - start
    gflop, remaining_warmup = None, warmup
    if count_flops and not agent.compiled:  # the counted update doubles as the first warm-up update
        gflop, remaining_warmup = counted_update(lambda: agent.train_step(batch)), max(warmup - 1, 0)
    for _ in range(remaining_warmup):
        agent.train_step(batch)
    start, start_cpu = time.perf_counter(), time.process_time()
    for _ in range(iters):
        agent.train_step(batch)
    elapsed, elapsed_cpu = time.perf_counter() - start, time.process_time() - start_cpu
    return {
        "impl": "sensei",
        "size": size,
        "preset": preset,
        "env": env_id if preset is not None else None,
        "precision": precision,
        "chosen_precision": agent.precision.precision,
        "channels_last": cfg.agent.channels_last,
        "compiled": list(agent.compiled),
        "first_update_sec": first_update,
        "threads": torch.get_num_threads(),
        "batch_size": batch_size,
        "batch_length": batch_length,
        "ensemble_size": ensemble_size,
        "iters": iters,
        # CPU seconds summed over threads: less sensitive than wall time to other processes' load.
        "cpu_sec_per_update": elapsed_cpu / iters,
        "sec_per_update": elapsed / iters,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,  # ru_maxrss is in KiB
        "params": sum(agent.parameter_count().values()),
        "gflop_per_update": gflop,
    }


def run_child(command: list[str], threads: int, timeout: float | None) -> dict:
    """Run one measurement in a fresh process and parse the JSON line it prints last."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    try:
        proc = subprocess.run(command, capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s: {' '.join(command)}"}
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        return {"error": f"exit {proc.returncode}: {' '.join(command)}\n{tail}"}
    return json.loads(lines[-1])


def common_flags(args: argparse.Namespace, size: str, precision: str) -> list[str]:
    flags = ["--size", size, "--threads", str(args.threads), "--warmup", str(args.warmup), "--iters", str(args.iters),
             "--batch-size", str(args.batch_size), "--batch-length", str(args.batch_length),
             "--ensemble-size", str(args.ensemble_size), "--precision", precision, "--seed", str(args.seed)]
    return flags + ([] if args.flops else ["--no-flops"])


def ours_command(args: argparse.Namespace, size: str, precision: str, compile_cache: str | None = None,
                 preset: str | None = None) -> list[str]:
    command = [sys.executable, str(Path(__file__).resolve()), "--measure-ours", *common_flags(args, size, precision)]
    if preset is not None:
        command += ["--preset", preset, "--env", args.env]
    if compile_cache is not None:
        command += ["--compile-cache", compile_cache]
        if args.compile_pieces:
            command += ["--compile-pieces", args.compile_pieces]
    if args.channels_last is not None:
        command.append("--channels-last" if args.channels_last else "--no-channels-last")
    return command


def sheeprl_command(args: argparse.Namespace, size: str, precision: str) -> list[str]:
    return [args.sheeprl_python, str(SHEEPRL_SCRIPT), "--actions", str(NUM_ACTIONS),
            *common_flags(args, size, precision)]


def peak_command(args: argparse.Namespace) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), "--measure-peak", "--threads", str(args.threads)]


def compare(ours: dict, sheeprl: dict | None, peak: dict | None, precision: str) -> dict:
    """Updates/s and GFLOP/s of each side, ours / sheeprl's, and the share of ``precision``'s matmul peak."""
    row = {"ours": ours, "sheeprl": sheeprl, "ratio": None}
    peak_gflops = peak.get(f"{precision}_gflops") if peak else None
    for side in ("ours", "sheeprl"):
        result = row[side]
        if result and "sec_per_update" in result:
            result["updates_per_sec"] = 1.0 / result["sec_per_update"]
            if result.get("gflop_per_update"):
                result["gflops"] = result["gflop_per_update"] / result["sec_per_update"]
                if peak_gflops:
                    result["peak_fraction"] = result["gflops"] / peak_gflops
    if "updates_per_sec" in ours and sheeprl and "updates_per_sec" in sheeprl:
        row["ratio"] = ours["updates_per_sec"] / sheeprl["updates_per_sec"]
    return row


def format_table(rows: dict[tuple[str, str, str], dict]) -> str:
    """The results as a markdown table, one row per (precision, size, compile)."""
    columns = ["precision", "size", "compile", "ours first update s", "ours s/update", "sheeprl s/update", "ratio",
               "target", "ours GFLOP/update",
               "ours GFLOP/s", "ours % of peak", "sheeprl GFLOP/update", "sheeprl GFLOP/s", "sheeprl % of peak",
               "ours peak RSS GB", "sheeprl peak RSS GB", "params ours / sheeprl (M)"]

    def cell(result: dict | None, key: str, fmt: str, scale: float = 1.0) -> str:
        if result is None:
            return "skipped"
        if "error" in result:
            return "failed"
        if result.get(key) is None:
            return "-"
        return format(result[key] * scale, fmt)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for (precision, size, compiled), row in rows.items():
        ours, sheeprl = row["ours"], row["sheeprl"]
        target = TARGET_RATIO.get((precision, size))
        cells = [
            precision, size, compiled, cell(ours, "first_update_sec", ".1f"),
            cell(ours, "sec_per_update", ".2f"), cell(sheeprl, "sec_per_update", ".2f"),
            "-" if row["ratio"] is None else f"{row['ratio']:.2f}x",
            "-" if target is None else f">= {target:g}x",
            cell(ours, "gflop_per_update", ".0f"), cell(ours, "gflops", ".1f"), cell(ours, "peak_fraction", ".1%"),
            cell(sheeprl, "gflop_per_update", ".0f"), cell(sheeprl, "gflops", ".1f"),
            cell(sheeprl, "peak_fraction", ".1%"),
            cell(ours, "peak_rss_gb", ".2f"), cell(sheeprl, "peak_rss_gb", ".2f"),
            f"{cell(ours, 'params', '.1f', 1e-6)} / {cell(sheeprl, 'params', '.1f', 1e-6)}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def machine_info() -> dict:
    """What the numbers depend on: CPU, cores, load (other processes running), torch version."""
    import torch

    from sensei.agent.precision import cpu_bf16_flags, cpu_model

    flags = cpu_bf16_flags()
    return {"cpu": cpu_model(), "cpu_bf16": ", ".join(flags) if flags else "none (no amx_bf16 / avx512_bf16)",
            "cores": os.cpu_count(), "torch": torch.__version__, "python": platform.python_version(),
            "loadavg_1m_start": os.getloadavg()[0]}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="tiny,S", help=f"comma-separated model sizes from {', '.join(SIZES)}")
    parser.add_argument("--size", choices=SIZES, help=argparse.SUPPRESS)  # one size, for --measure-ours
    parser.add_argument("--threads", type=int, default=2, help="torch threads of each measurement")
    parser.add_argument("--warmup", type=int, default=1, help="untimed updates before timing")
    parser.add_argument("--iters", type=int, default=3, help="timed updates")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--batch-length", type=int, default=64)
    parser.add_argument("--ensemble-size", type=int, default=8)
    parser.add_argument("--precision", default="fp32",
                        help="comma-separated from fp32, bf16, auto (bf16: autocast for ours, fabric bf16-mixed for "
                             "sheeprl; auto: ours only, what agent.precision=auto picks here)")
    parser.add_argument("--flops", action=argparse.BooleanOptionalAction, default=True,
                        help="count each side's GFLOP per update on its first warm-up update")
    parser.add_argument("--channels-last", action=argparse.BooleanOptionalAction, default=None,
                        help="ours only: agent.channels_last (default: the config's)")
    parser.add_argument("--compile", default="off",
                        help="ours: comma-separated from off, on (on: a first start with an empty inductor cache, "
                             "then a resumed start with the cache it left)")
    parser.add_argument("--compile-pieces", default=None,
                        help="comma-separated agent.compile_pieces for --compile on (default: the config's)")
    parser.add_argument("--compile-cache", default=None, help=argparse.SUPPRESS)  # for --measure-ours
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--presets", default=None,
                        help="comma-separated presets to time instead of --sizes (each at its own batch and sizes, "
                             "on --env's spaces; no sheeprl rows)")
    parser.add_argument("--preset", default=None, help=argparse.SUPPRESS)  # one preset, for --measure-ours
    parser.add_argument("--env", default="minihack:KeyChest", help="the env whose spaces --presets rows use")
    parser.add_argument("--sheeprl-python", default=DEFAULT_SHEEPRL_PYTHON,
                        help="python of a venv with sheeprl==0.8.4 installed")
    parser.add_argument("--skip-sheeprl", action="store_true", help="time ours only")
    parser.add_argument("--timeout", type=float, default=None, help="seconds allowed per measurement")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where the JSON results are written")
    parser.add_argument("--measure-ours", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--measure-peak", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.precision_list = [p.strip() for p in args.precision.split(",") if p.strip()]
    if not args.precision_list or any(p not in PRECISIONS for p in args.precision_list):
        parser.error(f"--precision must be a comma-separated list from {', '.join(PRECISIONS)}")
    args.compile_list = [c.strip() for c in args.compile.split(",") if c.strip()]
    if not args.compile_list or any(c not in ("off", "on") for c in args.compile_list):
        parser.error("--compile must be a comma-separated list from off, on")
    args.size_list = [s.strip() for s in args.sizes.split(",") if s.strip()]
    unknown = [s for s in args.size_list if s not in SIZES]
    if unknown:
        parser.error(f"unknown size(s) {', '.join(unknown)}; choose from {', '.join(SIZES)}")
    if args.iters < 1 or args.warmup < 0 or args.threads < 1:
        parser.error("--iters and --threads must be >= 1 and --warmup >= 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.measure_ours:
        result = measure_ours(args.size or args.size_list[0], args.threads, args.warmup, args.iters,
                              args.precision_list[0], args.channels_last, args.batch_size, args.batch_length,
                              args.ensemble_size, args.seed, args.flops, args.compile_cache, args.compile_pieces,
                              args.preset, args.env)
        print(json.dumps(result), flush=True)
        return 0
    if args.measure_peak:
        print(json.dumps(measure_peak(args.threads)), flush=True)
        return 0

    run_sheeprl = not args.skip_sheeprl
    if run_sheeprl and not Path(args.sheeprl_python).exists():
        print(f"sheeprl skipped: {args.sheeprl_python} does not exist (make a venv with `pip install sheeprl==0.8.4` "
              "and pass its python with --sheeprl-python)", file=sys.stderr)
        run_sheeprl = False

    info = machine_info()
    print("matmul peak ...", file=sys.stderr, flush=True)
    peak = run_child(peak_command(args), args.threads, args.timeout)
    if "error" in peak:
        print(f"peak measurement failed: {peak['error']}", file=sys.stderr)
        peak = None
    rows: dict[tuple[str, str, str], dict] = {}
    if args.presets:  # whole presets side by side, each precision in turn, eager only
        for precision in args.precision_list:
            for preset in [p.strip() for p in args.presets.split(",") if p.strip()]:
                print(f"[{precision} {preset}] sensei ...", file=sys.stderr, flush=True)
                result = run_child(ours_command(args, "tiny", precision, preset=preset), args.threads, args.timeout)
                if "error" in result:
                    print(f"[{precision} {preset}] failed: {result['error']}", file=sys.stderr)
                rows[(precision, preset, "off")] = compare(result, None, peak, precision)
        run_sheeprl, args.size_list = False, []
    with tempfile.TemporaryDirectory(prefix="update-speed-inductor-") as caches:
        for precision in args.precision_list:
            for size in args.size_list:
                tag = f"[{precision} {size}]"
                ours_runs: list[tuple[str, dict]] = []
                if "off" in args.compile_list:
                    print(f"{tag} sensei ...", file=sys.stderr, flush=True)
                    eager = run_child(ours_command(args, size, precision), args.threads, args.timeout)
                    ours_runs.append(("off", eager))
                if "on" in args.compile_list:  # both starts read and write one cache of this (precision, size)
                    cache = str(Path(caches) / f"{precision}-{size}")
                    for start in ("first start", "resumed start"):
                        print(f"{tag} sensei compiled, {start} ...", file=sys.stderr, flush=True)
                        ours_runs.append((f"on, {start}", run_child(ours_command(args, size, precision, cache),
                                                                     args.threads, args.timeout)))
                sheeprl = None
                if run_sheeprl and precision != "auto":  # sheeprl has no auto; compare it at fp32 / bf16
                    print(f"{tag} sheeprl ...", file=sys.stderr, flush=True)
                    sheeprl = run_child(sheeprl_command(args, size, precision), args.threads, args.timeout)
                for name, result in [*((f"sensei ({c})", r) for c, r in ours_runs), ("sheeprl", sheeprl)]:
                    if result and "error" in result:
                        print(f"{tag} {name} failed: {result['error']}", file=sys.stderr)
                for compiled, ours in ours_runs:
                    rows[(precision, size, compiled)] = compare(ours, sheeprl, peak, precision)
    info["loadavg_1m_end"] = os.getloadavg()[0]

    if peak:
        print(f"matmul peak ({PEAK_SIZE}^3, {args.threads} threads): fp32 {peak['fp32_gflops']:.0f} GFLOP/s, "
              f"bf16 {peak['bf16_gflops']:.0f} GFLOP/s")
    print(f"machine: {info['cpu']}, {info['cores']} cores, native bf16: {info['cpu_bf16']}, torch {info['torch']}")
    print(format_table(rows))
    if max(info["loadavg_1m_start"], info["loadavg_1m_end"]) > args.threads + 0.5:
        print(f"note: load average {info['loadavg_1m_start']:.1f} -> {info['loadavg_1m_end']:.1f} on "
              f"{info['cores']} cores: other processes were running, the numbers are noisy", file=sys.stderr)
    report = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": info,
        "settings": {k: v for k, v in vars(args).items()
                     if k not in ("measure_ours", "measure_peak", "size", "sizes", "precision", "out")},
        "matmul_peak": peak,
        "results": [{"precision": precision, "size": size, "compile": compiled, **row}
                    for (precision, size, compiled), row in rows.items()],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(f"results written to {args.out}", file=sys.stderr)
    failed = any("error" in (row[side] or {}) for row in rows.values() for side in ("ours", "sheeprl"))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
