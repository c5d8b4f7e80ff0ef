"""The package's shape (issue 23): no import circles, no long modules, phases with real signatures."""

from __future__ import annotations

import importlib.util
import inspect
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _structure():
    spec = importlib.util.spec_from_file_location("structure", ROOT / "benchmarks" / "structure.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["structure"] = module
    spec.loader.exec_module(module)
    return module


def test_no_import_circles_at_any_level():
    structure = _structure()
    edges = [e for e in structure.imports()
             if not (structure._is_ancestor(e[0], e[1]) or structure._is_ancestor(e[1], e[0]))]
    assert structure.circles(edges) == []


def test_the_circle_finder_finds_a_circle(tmp_path):
    """The check above could pass by finding nothing: a two-module circle must be reported."""
    structure = _structure()
    pkg = tmp_path / "sensei"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from sensei.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from sensei import a\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from sensei import a\n")
    edges = structure.imports(tmp_path)
    assert structure.circles(edges) == [["sensei.a", "sensei.sub.b"]]
    assert structure.circles(edges, top_only=True) == []  # the arrow back is a function-level import
    assert not any(a == "sensei.c" for a, *_ in edges)  # type-only imports are no arrows


def test_no_module_over_400_lines():
    structure = _structure()
    long = {name: n for name, path in structure.modules().items() if (n := len(path.read_text().splitlines())) > 400}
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
