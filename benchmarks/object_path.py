"""The path one object takes through the package: modules passed, and calls back up to a module already left.

    python benchmarks/object_path.py            # both paths of issue 33, on a small SENSEI run it makes first

Traces (``sys.setprofile``, every thread) one public call and records each sensei function that
*carries* the object: one of its arguments is it, or holds it in an attribute ``path``,
``run_dir``, ``root``, ``folder`` or ``cfg`` (a RunFolder, a Trainer). For a run folder "is it"
means a path that resolves to the folder; for a config, any :class:`sensei.config.Config` (a
config is copied on its way, each copy is the same config). Counted:

- **modules passed**: the sensei modules with a carrying function;
- **calls back up**: distinct call sites (nearest carrying caller -> callee function) of carrying
  calls from one module into another that the object had already been in and left: in the order of
  the carrying calls, the callee's module is neither the caller's nor the previous call's, but one
  seen before (A -> B -> ... -> A).

The two paths: the run folder from ``sensei.stages.reannotate`` (generation 2 on a SENSEI run)
and the config from ``sensei.phases.explore``. Debug sizes, one thread, a minute or two.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

_HOLDERS = ("path", "run_dir", "root", "folder", "cfg")


class Tracer:
    """Records carrying calls while active (a context manager)."""

    def __init__(self, is_it: Callable[[Any], bool]):
        self.is_it = is_it
        self.live: dict[int, str] = {}  # id(frame) -> module of a carrying frame still running
        self.modules: dict[str, int] = {}
        self.back_up: set[tuple[str, str]] = set()
        self.last: str | None = None  # the module of the latest carrying call

    def _carries(self, frame: Any) -> bool:
        code = frame.f_code
        n = code.co_argcount + code.co_kwonlyargcount
        if not n:
            return False
        values = frame.f_locals
        for name in code.co_varnames[:n]:
            value = values.get(name)
            if value is None or isinstance(value, (int, float, bool, bytes)) or type(value).__module__ == "torch":
                continue
            try:
                if self.is_it(value) or any(self.is_it(getattr(value, h, None)) for h in _HOLDERS
                                            if not isinstance(value, (str, os.PathLike))):
                    return True
            except Exception:  # noqa: BLE001 - a property that fails on a half-built object
                continue
        return False

    def _profile(self, frame: Any, event: str, arg: Any) -> None:
        if event == "return":
            self.live.pop(id(frame), None)
            return
        if event != "call":
            return
        module = frame.f_globals.get("__name__", "")
        if not module.startswith("sensei") or not self._carries(frame):
            return
        chain = []
        back = frame.f_back
        while back is not None:
            m = self.live.get(id(back))
            if m is not None and (not chain or chain[-1][0] != m):
                chain.append((m, back.f_code.co_qualname))
            back = back.f_back
        if chain and chain[0][0] != module and module != self.last and module in self.modules:
            self.back_up.add((f"{chain[0][0]}.{chain[0][1]}", f"{module}.{frame.f_code.co_qualname}"))
        self.live[id(frame)] = module
        self.last = module
        self.modules[module] = self.modules.get(module, 0) + 1

    def __enter__(self) -> Tracer:
        threading.setprofile(self._profile)
        sys.setprofile(self._profile)
        return self

    def __exit__(self, *exc: Any) -> None:
        sys.setprofile(None)
        threading.setprofile(None)  # type: ignore[arg-type]

    def summary(self, title: str) -> str:
        lines = [f"{title}: {len(self.modules)} modules passed, {len(self.back_up)} calls back up",
                 "  modules: " + ", ".join(sorted(self.modules))]
        lines += [f"  back up: {a} -> {b}" for a, b in sorted(self.back_up)]
        return "\n".join(lines)


def folder_is(path: Path) -> Callable[[Any], bool]:
    target = path.resolve()

    def is_it(value: Any) -> bool:
        return isinstance(value, (str, os.PathLike)) and bool(str(value)) and Path(value).resolve() == target

    return is_it


def is_config(value: Any) -> bool:
    from sensei.config import Config

    return isinstance(value, Config)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=None, help="scratch folder (default: a new temporary one)")
    args = parser.parse_args(argv)
    import sensei

    work = args.work or Path(tempfile.mkdtemp(prefix="sensei-path-"))
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    cfg = sensei.load_config("debug", ["agent.threads=1", "run.progress=false"])
    sensei.collect(work / "collect", cfg, steps=128)
    sensei.annotate(work / "collect", annotator="oracle", pairs=30, progress=False,
                    overrides={"annotate.same_episode": True})
    sensei.distill(work / "collect", epochs=1, progress=False)
    with Tracer(is_config) as config_path:
        sensei.explore(work / "sensei", cfg, motif=work / "collect" / "motif", steps=96)
    print(config_path.summary("the config from phases.explore"), flush=True)
    run_dir = work / "sensei"
    with Tracer(folder_is(run_dir)) as folder_path:
        sensei.reannotate(run_dir, steps=16, pairs=20, epochs=1, progress=False,
                          overrides={"annotate.same_episode": True})
    print(folder_path.summary("the run folder from stages.reannotate"))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
