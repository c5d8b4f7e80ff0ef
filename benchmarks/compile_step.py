"""Compile time and steady-state speed of ``agent.compile`` on this machine, per piece.

Each measurement runs in a fresh subprocess: build the agent (``agent.compile`` on or off, the
given pieces), time the first update (which compiles), then ``--warmup`` more and ``--iters``
timed ones on a random batch. Rows:

- eager;
- each piece of ``sensei.agent.compiled.PIECES`` alone, with an empty inductor cache;
- all pieces with an empty cache (a first start), then again with the cache it left (a resumed start).

    python benchmarks/compile_step.py --size tiny --batch-size 8 --batch-length 32 --threads 2 \\
        --out benchmarks/results/compile_step.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def measure(args: argparse.Namespace) -> dict:
    import gymnasium as gym
    import numpy as np
    import torch

    from sensei.agent import Agent
    from sensei.agent.precision import cpu_model
    from sensei.config import load_config

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    overrides = [f"agent.size={args.size}", f"agent.batch_size={args.batch_size}",
                 f"agent.batch_length={args.batch_length}", "agent.ensemble_size=8", "behavior.name=p2e",
                 f"agent.threads={args.threads}", "agent.device=cpu", f"agent.precision={args.precision}"]
    if args.pieces:
        overrides += ["agent.compile=true", f"agent.compile_pieces=[{args.pieces}]"]
    cfg = load_config("default", overrides)
    obs_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)})
    build = time.perf_counter()
    agent = Agent(obs_space, gym.spaces.Discrete(7), cfg)
    build = time.perf_counter() - build
    rng = np.random.default_rng(0)
    b, t = args.batch_size, args.batch_length
    batch = {"image": torch.from_numpy(rng.integers(0, 256, (b, t, 64, 64, 3), dtype=np.uint8)),
             "action": torch.nn.functional.one_hot(torch.from_numpy(rng.integers(0, 7, (b, t))), 7).float(),
             "reward": torch.zeros(b, t), "is_first": torch.zeros(b, t, dtype=torch.bool),
             "is_terminal": torch.zeros(b, t, dtype=torch.bool)}
    batch["is_first"][:, 0] = True
    start = time.perf_counter()
    agent.train_step(batch)
    first = time.perf_counter() - start
    for _ in range(args.warmup):
        agent.train_step(batch)
    times = []
    for _ in range(args.iters):
        start = time.perf_counter()
        agent.train_step(batch)
        times.append(time.perf_counter() - start)
    return {"pieces": list(agent.compiled), "first_update_s": first, "build_s": build,
            "s_per_update": float(np.median(times)), "times": times, "cpu": cpu_model(),
            "precision": agent.precision.precision}


def child(args: argparse.Namespace, pieces: str, cache: str) -> dict:
    command = [sys.executable, __file__, "--child", "--pieces", pieces, "--size", args.size,
               "--batch-size", str(args.batch_size), "--batch-length", str(args.batch_length),
               "--threads", str(args.threads), "--precision", args.precision, "--warmup", str(args.warmup),
               "--iters", str(args.iters)]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "TORCHINDUCTOR_CACHE_DIR": cache}
    out = subprocess.run(command, env=env, capture_output=True, text=True, timeout=args.timeout)
    if out.returncode != 0:
        return {"error": (out.stderr.strip().splitlines() or ["?"])[-1], "pieces": pieces}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--pieces", default="", help="comma-separated pieces to compile (child only)")
    parser.add_argument("--size", default="tiny")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--batch-length", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "auto"))
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--iters", type=int, default=5)
    parser.add_argument("--rows", default="eager,each,all", help="which rows: eager, each, all")
    parser.add_argument("--timeout", type=float, default=1800)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args)))
        return 0
    from sensei.agent.compiled import PIECES

    rows = []
    wanted = args.rows.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        if "eager" in wanted:
            rows.append({"row": "eager", **child(args, "", str(Path(tmp) / "none"))})
        if "each" in wanted:
            for piece in PIECES:
                rows.append({"row": f"{piece} only, first start", **child(args, piece, str(Path(tmp) / piece))})
        if "all" in wanted:
            cache = str(Path(tmp) / "all")
            rows.append({"row": "all pieces, first start", **child(args, ",".join(PIECES), cache)})
            rows.append({"row": "all pieces, resumed start", **child(args, ",".join(PIECES), cache)})
    print(f"{args.size} B{args.batch_size} x T{args.batch_length}, {args.threads} threads, {args.precision}")
    print("| row | first update s (compile) | s/update | pieces |")
    print("|---|---|---|---|")
    for row in rows:
        if "error" in row:
            print(f"| {row['row']} | error: {row['error'][:80]} | | |")
        else:
            print(f"| {row['row']} | {row['first_update_s']:.1f} | {row['s_per_update']:.3f} | "
                  f"{','.join(row['pieces']) or '-'} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows,
                                        "date": time.strftime("%Y-%m-%d %H:%M")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
