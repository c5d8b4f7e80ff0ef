"""The package's structure as a newcomer would draw it: modules, imports between them, circles.

    python benchmarks/structure.py            # summary: modules, arrows, circles, long modules
    python benchmarks/structure.py --verbose  # also every function-level import of a sensei module

Reads the source with ``ast`` (nothing is imported). An arrow A -> B is any import of B (or of a
name from B) in A; ``from sensei.x import y`` where ``y`` is a submodule counts as an arrow to
``sensei.x.y``. Function-level imports are counted apart: they are arrows a reader does not see
at the top of the file. ``tests/test_structure.py`` holds the package to what this prints.
"""
from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def modules(src: Path = SRC) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the ``sensei`` package."""
    out = {}
    for path in sorted((src / "sensei").rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(name: str, level: int, here: str, is_package: bool) -> str:
    if not level:
        return name
    base = here.split(".") if is_package else here.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def imports(src: Path = SRC) -> list[tuple[str, str, bool, int]]:
    """(importer, imported, top_level, line) for every import of a sensei module."""
    mods = modules(src)
    edges = []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        is_package = path.name == "__init__.py"
        top = {id(n) for n in tree.body}
        # Imports under `if TYPE_CHECKING:` are for readers and type checkers only: no arrow at run time.
        typing_only = {id(n) for node in tree.body if isinstance(node, ast.If)
                       and "TYPE_CHECKING" in ast.unparse(node.test) for n in ast.walk(node)}
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(node.module or "", node.level, mod, is_package)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for target in targets:
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if target and target.startswith("sensei") and target != mod:
                    edges.append((mod, target, id(node) in top, node.lineno))
    return edges


def circles(edges: list[tuple[str, str, bool, int]], top_only: bool = False) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    graph: dict[str, set[str]] = {}
    for a, b, top, _ in edges:
        if top or not top_only:
            graph.setdefault(a, set()).add(b)
            graph.setdefault(b, set())
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _is_ancestor(a: str, b: str) -> bool:
    return b.startswith(a + ".")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--verbose", action="store_true", help="list every function-level import")
    args = parser.parse_args(argv)
    mods = modules()
    edges = imports()
    # A package's __init__ importing its own submodules (re-exports) is not a circle a reader trips on.
    real = [e for e in edges if not (_is_ancestor(e[0], e[1]) or _is_ancestor(e[1], e[0]))]
    arrows = {(a, b) for a, b, _, _ in real}
    inner = [e for e in real if not e[2]]
    print(f"modules: {len(mods)}   arrows: {len(arrows)}   function-level imports: {len(inner)}")
    for comp in circles(real):
        print("circle (any import):", " <-> ".join(comp))
    for comp in circles(real, top_only=True):
        print("circle (top-level imports):", " <-> ".join(comp))
    long = sorted(((len(p.read_text().splitlines()), m) for m, p in mods.items()), reverse=True)
    print("modules over 400 lines:", ", ".join(f"{m} ({n})" for n, m in long if n > 400) or "none")
    if args.verbose:
        for a, b, _, line in sorted(inner):
            print(f"  {a}:{line} -> {b}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
