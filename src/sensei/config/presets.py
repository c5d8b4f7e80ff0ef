"""The named presets, read from the package data file ``presets.yaml``.

A preset is a mapping of dotted keys to typed values; its ``include`` list names presets applied
before its own keys. :data:`PRESETS` holds each preset with its includes already applied.
"""

from __future__ import annotations

from importlib import resources
from typing import Any

import yaml

from sensei.errors import ConfigError

INCLUDE = "include"


def _flatten(name: str, raw: dict[str, Any], seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """The keys of preset ``name`` with its includes applied first, left to right."""
    entry = raw[name]
    if not isinstance(entry, dict):
        raise ConfigError(f"presets.yaml: preset {name!r} must map dotted keys to values, got {entry!r}")
    out: dict[str, Any] = {}
    for included in entry.get(INCLUDE, []):
        if included not in raw or included in seen + (name,):
            raise ConfigError(f"presets.yaml: preset {name!r} includes {included!r}, which is unknown or "
                              "includes it back")
        out.update(_flatten(included, raw, seen + (name,)))
    out.update({key: value for key, value in entry.items() if key != INCLUDE})
    return out


def read_presets(text: str) -> dict[str, dict[str, Any]]:
    """``{name: {dotted key: value}}`` of a presets YAML text, includes applied."""
    raw = yaml.safe_load(text)
    if not isinstance(raw, dict):
        raise ConfigError("presets.yaml must map preset names to mappings of dotted keys")
    return {name: _flatten(name, raw) for name in raw}


PRESETS: dict[str, dict[str, Any]] = read_presets(
    resources.files("sensei.config").joinpath("presets.yaml").read_text(encoding="utf-8"))
