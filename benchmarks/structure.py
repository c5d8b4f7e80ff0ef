"""The package's structure as a newcomer would draw it: modules, imports between them, circles, floors.

    python benchmarks/structure.py            # summary: modules, arrows, circles, back arrows, long modules
    python benchmarks/structure.py --verbose  # also every function-level and type-only import of a sensei module

The graph and the floors are ``tests/test_structure.py``'s (read with ``ast``, nothing is imported);
that test holds the package to what this prints: no circle (type-only imports included), no arrow
from a floor to a higher one, no module over 400 lines.
"""
from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

_TEST = Path(__file__).resolve().parents[1] / "tests" / "test_structure.py"


def _structure():
    spec = importlib.util.spec_from_file_location("test_structure", _TEST)
    module = importlib.util.module_from_spec(spec)
    sys.modules["test_structure"] = module
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--verbose", action="store_true", help="list every function-level and type-only import")
    args = parser.parse_args(argv)
    s = _structure()
    mods = s.modules()
    real = s.arrows(s.imports())
    inner = [e for e in real if e[2] != "top"]
    print(f"modules: {len(mods)}   arrows: {len({(a, b) for a, b, _, _ in real})}   "
          f"function-level imports: {sum(e[2] == 'function' for e in real)}   "
          f"type-only imports: {sum(e[2] == 'typing' for e in real)}")
    for comp in s.circles(real):
        print("circle (any import):", " <-> ".join(comp))
    for comp in s.circles(real, kinds=("top",)):
        print("circle (top-level imports):", " <-> ".join(comp))
    for line in s.back_arrows(real):
        print("back arrow:", line)
    long = sorted(((len(p.read_text().splitlines()), m) for m, p in mods.items()), reverse=True)
    print("modules over 400 lines:", ", ".join(f"{m} ({n})" for n, m in long if n > 400) or "none")
    if args.verbose:
        for a, b, kind, line in sorted(inner):
            print(f"  {a}:{line} -> {b} ({kind})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
