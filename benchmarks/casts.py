"""How many dtype casts and copies one update makes: bf16 weights cast once vs per call, z blocks cached.

    python benchmarks/casts.py --size tiny --batch 8 --length 32 [--precision bf16]

Counts ``aten::_to_copy`` (casts) and ``aten::copy_`` calls and their self CPU time in one
``train_step`` (after one warm-up step) of the ``update_speed.py`` agent, with each of the two
cast savers on and off: ``low_precision_weights`` (frozen weights in bf16 for imagination) and
``MLP._z_weight``'s cache of the transposed z block. Counts do not depend on the machine; the times
do (say which CPU: ``lscpu``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from update_speed import NUM_ACTIONS, SIZES, build_agent, random_batch  # noqa: E402


def _uncached_z_weight(self, weight, start, size, dtype):
    from sensei.agent.nets import z_block

    return z_block(weight, start, size, dtype)


def count(size: str, precision: str, batch: int, length: int, swap: bool, cache: bool) -> dict[str, float]:
    import sensei.agent.agent as agent_module
    from sensei.agent.nets import MLP

    saved = agent_module.low_precision_weights, MLP._z_weight
    if not swap:
        agent_module.low_precision_weights = lambda *a, **k: contextlib.nullcontext()
    if not cache:
        MLP._z_weight = _uncached_z_weight
    try:
        agent = build_agent(size, precision, batch, length)
        data = random_batch(batch, length, NUM_ACTIONS, 0)
        agent.train_step(data)
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            agent.train_step(data)
    finally:
        agent_module.low_precision_weights, MLP._z_weight = saved
    events = {e.key: e for e in prof.key_averages()}
    out = {}
    for key in ("aten::_to_copy", "aten::copy_"):
        event = events.get(key)
        out[key] = (event.count if event else 0, (event.self_cpu_time_total / 1e6) if event else 0.0)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=SIZES, default="tiny")
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="bf16")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--length", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"{args.size} B{args.batch} x T{args.length} {args.precision}, {args.threads} threads")
    print(f"{'bf16 weights once':>18} {'z cache':>8} {'_to_copy calls':>15} {'s':>7} {'copy_ calls':>12} {'s':>7}")
    for swap, cache in ((False, False), (True, False), (False, True), (True, True)):
        if args.precision == "fp32" and swap:
            continue  # nothing to swap in fp32
        c = count(args.size, args.precision, args.batch, args.length, swap, cache)
        print(f"{str(swap):>18} {str(cache):>8} {c['aten::_to_copy'][0]:>15} {c['aten::_to_copy'][1]:>7.3f} "
              f"{c['aten::copy_'][0]:>12} {c['aten::copy_'][1]:>7.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
