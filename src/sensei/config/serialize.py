"""A config as plain data and as a run folder's ``config.yaml``, and the difference of two configs."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import yaml

from sensei.config.loader import from_dict
from sensei.config.schema import SIZES, Config
from sensei.config.variants import describe_variant, resolve_variant
from sensei.errors import ConfigError


def to_dict(cfg: Config) -> dict[str, dict[str, Any]]:
    """The config as nested plain data (tuples as lists, so it is plain YAML)."""
    return {section: {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
            for section, values in dataclasses.asdict(cfg).items()}


def flat_dict(cfg: Config) -> dict[str, Any]:
    """``{"section.key": value}`` of every field (``env.kwargs`` stays one mapping)."""
    return {f"{section}.{key}": value for section, values in to_dict(cfg).items() for key, value in values.items()}


def changed_keys(old: Config, new: Config, sections: Collection[str] | None = None,
                 allowed: Collection[str] = ()) -> list[str]:
    """The dotted keys whose values differ between ``old`` and ``new`` (within ``sections``,
    leaving out ``allowed``), sorted; a changed ``agent.size`` stands for the sizes it fills in."""
    before, after = flat_dict(resolve_variant(old)), flat_dict(resolve_variant(new))  # as the runs use them
    keys = sorted(k for k in after if after[k] != before.get(k) and k not in allowed
                  and (sections is None or k.split(".", 1)[0] in sections))
    if "agent.size" in keys:
        follow = {f"agent.{k}" for k, v in SIZES[new.agent.size].items()
                  if after[f"agent.{k}"] == v and before.get(f"agent.{k}") == SIZES[old.agent.size][k]}
        keys = ["agent.size"] + [k for k in keys if k not in follow and k != "agent.size"]
    return keys


def describe_changes(old: Config, new: Config, keys: Sequence[str], limit: int = 4) -> str:
    """``"a.b: 1 -> 2, ..."`` for the first ``limit`` of ``keys``."""
    before, after = flat_dict(resolve_variant(old)), flat_dict(resolve_variant(new))
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return ", ".join(f"{k}: {before.get(k)!r} -> {after[k]!r}" for k in keys[:limit]) + more


def save_config(cfg: Config, path: str | os.PathLike[str], notes: Sequence[str] = ()) -> None:
    """Write the config as YAML, atomically, headed by comments saying what its null variant keys
    resolve to (and any ``notes``, e.g. the precision chosen); variant keys stay null so that the
    stored ``behavior.variant`` keeps deciding them when the file is loaded and changed."""
    from sensei.utils import atomic_write_text  # here: sensei.utils imports numpy, which `--help` does without

    header = [f"# {describe_variant(cfg)}", *(f"# {line}" for line in notes)]
    text = "\n".join(header) + "\n" + yaml.safe_dump(to_dict(cfg), sort_keys=False)
    atomic_write_text(Path(path), text)


def read_config(path: str | os.PathLike[str]) -> Config:
    """Read a config YAML written by :func:`save_config`; a ConfigError naming the file when it is
    missing, empty, garbled or holds bad values."""
    path = Path(path)
    fix = (f"restore it with `sensei doctor {path.parent} --fix` (from the run's checkpoint), "
           "or delete it to start the run afresh")
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path} does not exist; is {path.parent} a run folder?") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path} cannot be read ({err})", fix=fix) from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path} is not valid YAML ({str(err).splitlines()[0]})", fix=fix) from err
    if not isinstance(data, dict) or not data:
        raise ConfigError(f"{path} is {'empty' if not data else 'not a config mapping'}", fix=fix)
    try:
        return from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}", fix=fix) from err
