"""Building a config: presets, then typed changes, then the model sizes, then validation.

``load_config(presets, changes, base=...)`` starts from ``base`` (default: the defaults),
applies the named presets left to right, then ``changes`` ({dotted key: typed value}), fills the
model sizes left at null from ``agent.size`` and validates the result.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from sensei.config.presets import PRESETS
from sensei.config.schema import SIZES, Config, field_type, fill_sizes, find_field
from sensei.config.validate import validate
from sensei.config.values import KWARGS_PREFIX, coerce, parse_override, unknown_key
from sensei.config.variants import unresolve_variant
from sensei.errors import ConfigError, did_you_mean

#: Changes to a config: ``{dotted key: typed value}``; or the command line's ``"key=value"`` texts,
#: read by :func:`sensei.config.values.parse_override`.
Changes = Mapping[str, Any] | Sequence[str]


def set_key(cfg: Config, key: str, value: Any) -> None:
    """Set one dotted key in place to a typed value, checked against the field's type;
    ``env.kwargs.NAME`` sets one constructor argument of the env family."""
    if key.startswith(KWARGS_PREFIX) and len(key) > len(KWARGS_PREFIX):
        cfg.env.kwargs[key[len(KWARGS_PREFIX):]] = value
        return
    if find_field(key) is None:
        raise unknown_key(key)
    section_name, name = key.split(".")
    section = getattr(cfg, section_name)
    value = coerce(value, field_type(key), key)
    if key == "agent.size" and value != cfg.agent.size:
        old = SIZES[cfg.agent.size]  # a size at the old agent.size's value follows the new one
        for size_key, size_value in old.items():
            if getattr(cfg.agent, size_key) == size_value:
                setattr(cfg.agent, size_key, None)
    setattr(section, name, value)
    if section_name == "agent":
        fill_sizes(cfg.agent)  # a size set to null, or left by a change of agent.size, from agent.size


def resolve_sizes(cfg: Config) -> Config:
    """Fill the model dimensions left at None from ``agent.size`` (a config is kept filled; this fills
    one whose sizes were set to None by hand)."""
    fill_sizes(cfg.agent)
    return cfg


def typed_changes(changes: Changes | None) -> Iterable[tuple[str, Any]]:
    """``(key, typed value)`` of ``changes``, reading the command line's ``"key=value"`` texts."""
    if changes is None:
        return []
    if isinstance(changes, Mapping):
        return changes.items()
    if isinstance(changes, str):
        raise ConfigError(f"changes must be a mapping {{key: value}} or a list of key=value texts, got {changes!r}")
    return (parse_override(text) for text in changes)


def apply_presets(cfg: Config, presets: str | Sequence[str]) -> Config:
    """Apply the named presets to ``cfg`` in place, left to right."""
    for name in [presets] if isinstance(presets, str) else presets:
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r} (known: {', '.join(PRESETS)}){did_you_mean(name, PRESETS)}")
        for key, value in PRESETS[name].items():
            set_key(cfg, key, value)
    return cfg


def load_config(presets: str | Sequence[str] = "default", changes: Changes | None = None,
                base: Config | None = None) -> Config:
    """A validated config: ``base`` (default: the defaults; not changed) with the presets applied left
    to right, then ``changes`` ({dotted key: typed value}, or ``"key=value"`` texts), sizes filled in."""
    cfg = copy.deepcopy(base) if base is not None else Config()
    apply_presets(cfg, presets)
    for key, value in typed_changes(changes):
        set_key(cfg, key, value)
    return validate(resolve_sizes(cfg))


def apply_changes(cfg: Config, changes: Changes | None) -> Config:
    """A validated copy of ``cfg`` (not changed) with ``changes`` ({dotted key: typed value}, or ``"key=value"``
    texts) applied, sizes filled in: ``load_config`` with no preset on top of ``cfg``."""
    return load_config([], changes, base=cfg)


def from_dict(data: Mapping[str, Any] | None) -> Config:
    """Rebuild a config from :func:`sensei.config.serialize.to_dict` output, validating every key."""
    cfg = Config()
    sections = {f.name for f in dataclasses.fields(cfg)}
    for section, values in (data or {}).items():
        if section not in sections:
            raise ConfigError(f"unknown config section {section!r}")
        if values is not None and not isinstance(values, Mapping):
            raise ConfigError(f"config section {section!r} must map keys to values, got {values!r:.60}")
        items = sorted((values or {}).items(), key=lambda kv: kv[0] != "size")  # agent.size before the sizes it fills
        for key, value in items:
            set_key(cfg, f"{section}.{key}", value)
    # Configs written before variant keys were stored as null hold every key filled in: a value
    # equal to its variant's follows the variant (sensei.config.variants.unresolve_variant).
    return validate(resolve_sizes(unresolve_variant(cfg)))
