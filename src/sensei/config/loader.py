"""Building a config: presets, then typed changes, then the model sizes, then validation.

``load_config(presets, changes, base=...)`` starts from ``base`` (default: the defaults),
applies the named presets left to right, then ``changes`` ({dotted key: typed value}), fills the
model sizes left at null from ``agent.size`` and validates the result.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, cast

from sensei.config.presets import PRESETS
from sensei.config.schema import SIZES, Config, field_type, find_field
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
    derived = _derived(cfg)
    if key == "agent.size" and value != cfg.agent.size:
        for size_key in list(derived):  # the sizes filled from the old agent.size follow the new one
            setattr(cfg.agent, size_key.split(".", 1)[1], None)
            derived.discard(size_key)
    derived.discard(key)  # set explicitly: no longer filled from agent.size
    setattr(section, name, value)


def _derived(cfg: Config) -> set[str]:
    """The keys :func:`resolve_sizes` filled in (not set by anyone): a change of agent.size refills them."""
    return cast(set[str], cfg.__dict__.setdefault("_derived_sizes", set()))


def resolve_sizes(cfg: Config) -> Config:
    """Fill the model dimensions left at None from ``agent.size``."""
    derived = _derived(cfg)
    for name, value in SIZES[cfg.agent.size].items():
        if getattr(cfg.agent, name) is None:
            setattr(cfg.agent, name, value)
            derived.add(f"agent.{name}")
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
        for key, value in (values or {}).items():
            set_key(cfg, f"{section}.{key}", value)
    for name, value in SIZES[cfg.agent.size].items():  # sizes equal to agent.size's follow it
        if getattr(cfg.agent, name) == value:
            _derived(cfg).add(f"agent.{name}")
    # Configs written before variant keys were stored as null hold every key filled in: a value
    # equal to its variant's follows the variant (sensei.config.variants.unresolve_variant).
    return validate(resolve_sizes(unresolve_variant(cfg)))
