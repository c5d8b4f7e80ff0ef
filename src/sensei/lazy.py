"""Import-time helpers that load nothing heavy, so that ``sensei --help`` answers at once."""

from __future__ import annotations

import importlib
import sys


def lazy_getattr(package: str, names: dict[str, str]):
    """A module ``__getattr__`` (PEP 562) importing ``names`` ({attribute: module}) on first use."""

    def __getattr__(name: str):
        if name in names:
            value = getattr(importlib.import_module(names[name]), name)
            setattr(sys.modules[package], name, value)
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
