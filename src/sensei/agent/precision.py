"""Which float precision a run's train step uses: ``agent.precision`` = ``auto``, ``fp32`` or ``bf16``.

bf16 autocast pays only where the hardware multiplies bf16 natively. On a CPU with AMX or
AVX-512 BF16 a bf16 matmul is several times faster than fp32; on one without (measured on an
AMD EPYC of this project's machines: a 512^3 matmul at 110 GFLOP/s in fp32 and 1.2 GFLOP/s in
bf16) it is two orders of magnitude slower. ``auto`` therefore decides by measurement: a small
matmul timed in both dtypes, once per machine (CPU model, flags, torch version and thread
count), cached in ``$SENSEI_CACHE_DIR`` (default ``~/.cache/sensei``) so later runs decide at
once. CUDA: ``auto`` is bf16 where the device supports it. An explicit ``bf16`` on a CPU without
native bf16 runs as asked but warns once with the measured ratio.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from sensei.errors import warn

PRECISIONS = ("auto", "fp32", "bf16")
MATMUL_SIZE = 512  # big enough for the matrix units, small enough that slow bf16 costs ~0.3 s
MIN_SPEEDUP = 1.0  # auto picks bf16 when its matmul is at least this much faster than fp32's
CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@dataclass(frozen=True)
class Choice:
    """What a run computes in and why (``reason`` is the run's first log line)."""

    precision: str  # fp32 | bf16
    reason: str
    speedup: float | None = None  # measured fp32 time / bf16 time of the matmul (CPU only)


def cache_dir() -> Path:
    """Where per-machine measurements are kept: ``$SENSEI_CACHE_DIR``, else ``~/.cache/sensei``."""
    return Path(os.environ.get("SENSEI_CACHE_DIR") or Path.home() / ".cache" / "sensei")


def cpu_model() -> str:
    """The CPU's model name (``lscpu``'s), or the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_bf16_flags() -> tuple[str, ...]:
    """The native-bf16 CPU flags this CPU reports (amx_bf16, avx512_bf16); empty where none or unknown."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return tuple(f for f in CPU_BF16_FLAGS if f in flags)


def _machine_key() -> str:
    text = "|".join([cpu_model(), ",".join(cpu_bf16_flags()), torch.__version__, str(torch.get_num_threads())])
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _time_matmul(dtype: torch.dtype, size: int, reps: int) -> float:
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    torch.mm(a, b)  # warm-up: first call pays for kernel selection
    best = float("inf")
    for _ in range(reps):
        start = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - start)
    return best


def measure_cpu_speedup(size: int = MATMUL_SIZE, reps: int = 3) -> float:
    """fp32 time / bf16 time of a ``size``^3 matmul on this CPU (> 1: bf16 is faster)."""
    with torch.no_grad():
        fp32 = _time_matmul(torch.float32, size, reps)
        bf16 = _time_matmul(torch.bfloat16, size, reps)
    return fp32 / max(bf16, 1e-12)


def cpu_speedup() -> float:
    """The measured bf16 speedup of this machine, from the cache when it holds one."""
    path = cache_dir() / "precision.json"
    key = _machine_key()
    try:
        cached = json.loads(path.read_text())
        if isinstance(cached, dict) and isinstance(cached.get(key), dict):
            return float(cached[key]["speedup"])
    except (OSError, ValueError, KeyError, TypeError):
        cached = {}
    speedup = measure_cpu_speedup()
    cached = cached if isinstance(cached, dict) else {}
    cached[key] = {"speedup": speedup, "cpu": cpu_model(), "flags": list(cpu_bf16_flags()),
                   "torch": torch.__version__, "threads": torch.get_num_threads(),
                   "measured": time.strftime("%Y-%m-%dT%H:%M:%S")}
    try:
        from sensei.utils import atomic_write_text

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(cached, indent=1))
    except OSError:
        pass  # a read-only home: measure again next time
    return speedup


def _cpu_text(speedup: float) -> str:
    flags = ", ".join(cpu_bf16_flags()) or "no native bf16"
    return f"{cpu_model()}, {flags}: bf16 matmul {speedup:.2g}x fp32"


_warned: set[str] = set()


def choose_precision(requested: str, device: torch.device) -> Choice:
    """Resolve ``agent.precision`` for ``device``: ``auto`` by measurement, explicit values as given
    (an explicit bf16 on a CPU without native bf16 warns once)."""
    if requested not in PRECISIONS:
        raise ValueError(f"agent.precision must be one of {', '.join(PRECISIONS)}, got {requested!r}")
    if device.type == "cuda":
        if requested != "auto":
            return Choice(requested, f"agent.precision={requested} on {device}")
        ok = torch.cuda.is_bf16_supported()
        return Choice("bf16" if ok else "fp32",
                      f"agent.precision=auto: {'bf16' if ok else 'fp32'} ({device} "
                      f"{'supports' if ok else 'lacks'} bf16)")
    if device.type != "cpu":
        return Choice("fp32" if requested == "auto" else requested, f"agent.precision={requested} on {device}")
    if requested == "fp32":
        return Choice("fp32", "agent.precision=fp32")
    speedup = cpu_speedup()
    if requested == "bf16":
        if speedup < MIN_SPEEDUP:
            text = (f"agent.precision=bf16 on a CPU without native bf16: {_cpu_text(speedup)}, so every "
                    "update runs many times slower than fp32; use agent.precision=auto (or fp32)")
            if text not in _warned:
                _warned.add(text)
                warn(text)
        return Choice("bf16", f"agent.precision=bf16 ({_cpu_text(speedup)})", speedup)
    chosen = "bf16" if speedup >= MIN_SPEEDUP else "fp32"
    return Choice(chosen, f"agent.precision=auto: {chosen} ({_cpu_text(speedup)})", speedup)
