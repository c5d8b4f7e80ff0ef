"""Import-time helpers that load nothing heavy, so that ``sensei --help`` answers at once."""

from __future__ import annotations

import importlib
import sys
import types


def make_module_callable(module_name: str, function_path: str) -> None:
    """Make the module ``module_name`` callable as the function ``function_path`` ("pkg.mod:name").

    ``sensei.annotate`` and ``sensei.pipeline`` are both a (sub)module and a phase function of the
    public API; Python sets a submodule as an attribute of its parent on import, so the module
    itself is made callable instead of letting the import replace the function.
    """
    module_path, name = function_path.split(":")

    class _CallableModule(types.ModuleType):
        def __call__(self, *args, **kwargs):
            return getattr(importlib.import_module(module_path), name)(*args, **kwargs)

    sys.modules[module_name].__class__ = _CallableModule


def lazy_getattr(package: str, names: dict[str, str]):
    """A module ``__getattr__`` (PEP 562) importing ``names`` ({attribute: module}) on first use."""

    def __getattr__(name: str):
        if name in names:
            value = getattr(importlib.import_module(names[name]), name)
            setattr(sys.modules[package], name, value)
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
