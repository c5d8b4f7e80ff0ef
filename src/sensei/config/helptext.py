"""Help text of every key, read from the fields' ``metadata`` (what ``sensei config --keys`` prints)."""

from __future__ import annotations

import dataclasses
from typing import Any

from sensei.config.schema import Config


def field_help(section_cls: type[Any]) -> dict[str, str]:
    """``{field name: help text}`` of a config section dataclass."""
    return {f.name: f.metadata.get("help", "") for f in dataclasses.fields(section_cls)}


def keys_help(cfg: Config | None = None) -> list[tuple[str, Any, str]]:
    """``(dotted key, value, help)`` for every key: the value in ``cfg`` (default: the defaults)."""
    cfg = cfg or Config()
    rows = []
    for section in dataclasses.fields(cfg):
        values = getattr(cfg, section.name)
        helps = field_help(type(values))
        for f in dataclasses.fields(values):
            rows.append((f"{section.name}.{f.name}", getattr(values, f.name), helps[f.name]))
    return rows
