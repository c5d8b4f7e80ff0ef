"""Validation: every value within its field's range, every name known, and the checks across fields."""

from __future__ import annotations

import dataclasses
from typing import Any

from sensei.config.behaviors import BEHAVIORS, behavior_spec
from sensei.config.schema import SECTIONS, Config
from sensei.errors import ConfigError, did_you_mean


def in_range(value: float, spec: str) -> bool:
    """Whether ``value`` satisfies the range ``spec``: ``"> 0"``, ``">= 1"`` or an interval like ``"(0, 1]"``."""
    if spec.startswith(">="):
        return value >= float(spec[2:])
    if spec.startswith(">"):
        return value > float(spec[1:])
    low, high = (float(x) for x in spec[1:-1].split(","))
    above = low <= value if spec[0] == "[" else low < value
    below = value <= high if spec[-1] == "]" else value < high
    return above and below


def ranges() -> dict[str, str]:
    """``{dotted key: range}`` of every field that declares one (in its ``metadata``)."""
    return {f"{name}.{f.name}": f.metadata["range"] for name, cls in SECTIONS.items()
            for f in dataclasses.fields(cls) if f.metadata.get("range")}


def check_ranges(cfg: Config) -> None:
    """A :class:`ConfigError` naming the key and the fix for the first value outside its field's range."""
    for key, spec in ranges().items():
        section, name = key.split(".")
        value = getattr(getattr(cfg, section), name)
        items: list[Any] = list(value) if isinstance(value, (list, tuple)) else [value]
        for item in items:
            if item is not None and not in_range(item, spec):
                what = "each value of " + key if isinstance(value, (list, tuple)) else key
                rule = f"be {spec}" if spec.startswith(">") else f"lie in {spec}"
                raise ConfigError(f"{what} must {rule}, got {item!r}; fix it with --set {key}=...")


def validate(cfg: Config) -> Config:
    """Every value's range (its field's ``metadata``), every name (behaviours, baselines) and the
    cross-field checks, so that a bad setting fails before any work."""
    a = cfg.agent
    behavior_spec(cfg.behavior.name)
    check_ranges(cfg)
    if a.retnorm_low >= a.retnorm_high:
        raise ConfigError(f"agent.retnorm_low ({a.retnorm_low}) must be below agent.retnorm_high ({a.retnorm_high})")
    if a.imag_last > a.batch_length:
        raise ConfigError(f"agent.imag_last ({a.imag_last}) is longer than a training sequence (agent.batch_length "
                          f"{a.batch_length})", fix="set agent.imag_last <= agent.batch_length (0: every state)")
    n = cfg.annotate
    if not n.views or not all(isinstance(v, str) and v for v in n.views):
        raise ConfigError("annotate.views needs at least one frame name, e.g. [main]")
    p = cfg.pipeline
    for name in p.baselines:
        if name not in BEHAVIORS:
            raise ConfigError(f"pipeline.baselines: unknown behaviour {name!r} (known: {', '.join(BEHAVIORS)})"
                              f"{did_you_mean(name, BEHAVIORS)}")
    if not p.seeds or not all(isinstance(x, int) and not isinstance(x, bool) for x in p.seeds):
        raise ConfigError(f"pipeline.seeds must be a list of integers like [0, 1], got {p.seeds!r}")
    return cfg
