"""The package's shape (issues 23, 33): no import circles (type-only imports included), floors that never
import a higher floor, no long modules, phases with real signatures.

Self-contained: the import graph is read here with ``ast`` (nothing is imported).
``python benchmarks/structure.py`` prints the same graph's summary.
"""

from __future__ import annotations

import ast
import inspect
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: The floors, lowest first: a module may import its own floor and the ones below, never one above.
#: Each entry is a module or a package (every module under it), the longest matching entry decides.
FLOORS: list[tuple[str, ...]] = [
    # 0: helpers that import no other floor
    ("sensei.errors", "sensei.paths", "sensei.lazy", "sensei.schedule", "sensei.utils", "sensei.guard",
     "sensei.progress"),
    # 1: configuration as data, and the phases' results
    ("sensei.config", "sensei.results"),
    # 2: environments, replay storage, the agent core
    ("sensei.envs", "sensei.data", "sensei.agent"),
    # 3: labels, the run folder, the loop's per-step records, the rollout
    ("sensei.labeling", "sensei.rundir", "sensei.episode", "sensei.rollout"),
    # 4: R_psi (distilled from label stores, written like a run folder)
    ("sensei.motif",),
    # 5: a trained run's artifacts
    ("sensei.trained",),
    # 6: what reads a trained run: the policy API, the reports, the doctor
    ("sensei.policy", "sensei.report", "sensei.doctor"),
    # 7: the loops (DreamerV3's, the SB3 baselines') and evaluation
    ("sensei.run", "sensei.baselines", "sensei.eval"),
    # 8, 9: the phases, and the stages over them
    ("sensei.phases",),
    ("sensei.stages",),
    # 10: what drives the phases: experiments, the command line, the package's public names
    ("sensei.experiment", "sensei.cli", "sensei"),
]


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


def imports(src: Path = SRC) -> list[tuple[str, str, str, int]]:
    """(importer, imported, kind, line) for every import of a sensei module; kind: ``top`` (module level),
    ``function`` (inside a function) or ``typing`` (under ``if TYPE_CHECKING:``). An import of a name from a
    package that is one of its submodules (``from sensei.x import y``) is an arrow to ``sensei.x.y``."""
    mods = modules(src)
    edges = []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        is_package = path.name == "__init__.py"
        top = {id(n) for n in tree.body}
        typing_only = {id(n) for node in tree.body if isinstance(node, ast.If)
                       and "TYPE_CHECKING" in ast.unparse(node.test) for n in ast.walk(node)}
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(node.module or "", node.level, mod, is_package)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            kind = "typing" if id(node) in typing_only else "top" if id(node) in top else "function"
            for target in targets:
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if target and target.startswith("sensei") and target != mod:
                    edges.append((mod, target, kind, node.lineno))
    return edges


def _is_ancestor(a: str, b: str) -> bool:
    return b.startswith(a + ".")


def arrows(edges: list[tuple[str, str, str, int]]) -> list[tuple[str, str, str, int]]:
    """The edges between modules that are not package and member (a package's ``__init__`` re-exporting or
    lazily importing its own submodules is no arrow a reader trips on)."""
    return [e for e in edges if not (_is_ancestor(e[0], e[1]) or _is_ancestor(e[1], e[0]))]


def circles(edges: list[tuple[str, str, str, int]], kinds: tuple[str, ...] = ("top", "function", "typing")
            ) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), over the edges of ``kinds``."""
    graph: dict[str, set[str]] = {}
    for a, b, kind, _ in edges:
        if kind in kinds:
            graph.setdefault(a, set()).add(b)
            graph.setdefault(b, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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


def floor(module: str, floors: list[tuple[str, ...]] = FLOORS) -> int:
    """The floor of ``module``: that of the longest entry of ``floors`` that is it or a package above it."""
    best, level = -1, None
    for n, entries in enumerate(floors):
        for entry in entries:
            if (module == entry or module.startswith(entry + ".")) and len(entry) > best:
                best, level = len(entry), n
    if level is None:
        raise KeyError(f"{module} is on no floor")
    return level


def back_arrows(edges: list[tuple[str, str, str, int]], floors: list[tuple[str, ...]] = FLOORS) -> list[str]:
    """Every import (of any kind) from a module to one on a higher floor, as ``a:line -> b (floor x -> y)``."""
    return [f"{a}:{line} -> {b} (floor {floor(a, floors)} -> {floor(b, floors)}, {kind})"
            for a, b, kind, line in arrows(edges) if floor(b, floors) > floor(a, floors)]


def test_no_import_circles_at_any_level_type_only_imports_included():
    assert circles(arrows(imports())) == []


def test_no_floor_imports_a_higher_one():
    assert back_arrows(imports()) == []


def test_every_module_is_on_a_floor():
    for module in modules():
        floor(module)


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


def test_the_circle_finder_finds_a_circle_also_through_a_type_only_import(tmp_path):
    """The checks above could pass by finding nothing: a two-module circle must be reported, also when its
    arrow back is a function-level or a type-only import."""
    src = _package(tmp_path, {
        "sensei/__init__.py": "", "sensei/sub/__init__.py": "", "sensei/a.py": "from sensei.sub import b\n",
        "sensei/sub/b.py": "def f():\n    from sensei import a\n",
        "sensei/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from sensei import d\n",
        "sensei/d.py": "import sensei.c\n"})
    edges = arrows(imports(src))
    assert circles(edges) == [["sensei.a", "sensei.sub.b"], ["sensei.c", "sensei.d"]]
    assert circles(edges, kinds=("top",)) == []  # both arrows back are no module-level imports
    assert ("sensei.c", "sensei.d", "typing", 3) in edges


def test_the_layering_rule_fails_on_a_new_back_arrow(tmp_path):
    """A low floor importing a high one, at any level, is reported."""
    src = _package(tmp_path, {
        "sensei/__init__.py": "", "sensei/utils.py": "def f():\n    from sensei import run\n",
        "sensei/run.py": "from sensei import utils\n",
        "sensei/config.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from sensei.run import X\n"})
    floors = [("sensei.utils",), ("sensei.config",), ("sensei.run", "sensei")]
    found = back_arrows(imports(src), floors)
    assert found == ["sensei.config:3 -> sensei.run (floor 1 -> 2, typing)",
                     "sensei.utils:2 -> sensei.run (floor 0 -> 2, function)"]
    assert back_arrows(imports(SRC)) == []  # and the real package has none


def test_no_module_over_400_lines():
    long = {name: n for name, path in modules().items() if (n := len(path.read_text().splitlines())) > 400}
    assert long == {}


def test_module_callables_are_gone():
    import sensei
    import sensei.utils

    assert not hasattr(sensei.utils, "make_module_callable")
    assert inspect.isfunction(sensei.annotate) and inspect.isfunction(sensei.pipeline)


PHASES = ("collect", "explore", "train", "annotate", "distill", "finetune", "reannotate", "pipeline", "demo")


@pytest.mark.parametrize("name", PHASES)
def test_every_phase_shows_its_real_signature_and_result_type(name):
    import sensei

    phase = getattr(sensei, name)
    signature = inspect.signature(phase)
    params = list(signature.parameters.values())
    assert params and params[0].name in ("run_dir", "root")  # one shape: the folder first
    assert not any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params)
    assert signature.return_annotation is not inspect.Signature.empty
    assert name in sensei.__all__


def test_the_phase_table_names_every_phase():
    from sensei import phases

    assert {name: fn.__name__ for name, fn in phases.PHASES.items()} == {name: name for name in phases.PHASES}
    assert set(phases.PHASES) == {"collect", "annotate", "distill", "explore", "train", "finetune"}
