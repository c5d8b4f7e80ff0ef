"""The command line's config flags: ``--preset``, ``--set KEY=VALUE`` and the common shortcuts.

:func:`add_config_arguments` adds the flags to an argparse parser and :func:`config_from_args`
resolves them; the ``--set`` texts are read into typed values here, once.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from sensei.config.loader import load_config, set_key
from sensei.config.presets import PRESETS
from sensei.config.schema import Config
from sensei.config.values import parse_override


def add_config_arguments(parser: argparse.ArgumentParser, env: bool = True, steps: bool = True,
                         seed: bool = True) -> None:
    """Add ``--preset``/``--set`` (and the common shortcuts) to an argparse parser."""
    parser.add_argument("--preset", action="append", default=None, metavar="NAME",
                        help=f"named preset(s), applied in order (known: {', '.join(PRESETS)})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set agent.size=tiny (repeatable; "
                             "`sensei config --keys` lists every key)")
    if env:
        parser.add_argument("--env", help="environment id, e.g. minigrid:DoorKey-5x5 (= env.id)")
    if steps:
        parser.add_argument("--steps", type=int, help="environment steps (= run.steps)")
    if seed:
        parser.add_argument("--seed", type=int, help="seed (= run.seed and env.seed)")


def config_from_args(args: argparse.Namespace, extra: Mapping[str, Any] | None = None,
                     flags: Mapping[str, str] | None = None, defaults: Mapping[str, Any] | None = None) -> Config:
    """Resolve the config named by :func:`add_config_arguments`' flags.

    Applied in order: ``defaults`` (the command's own defaults), the presets, ``flags`` (argparse
    dest -> dotted key, for the flags the user gave, i.e. not None), ``extra``, then ``--set``.
    """
    # The command's defaults go under the presets unresolved: a preset's agent.size must still fill the sizes.
    base = None
    if defaults:
        base = Config()
        for key, value in defaults.items():
            set_key(base, key, value)
    changes: dict[str, Any] = {}
    for dest, key in (flags or {}).items():
        value = getattr(args, dest, None)
        if value is not None:
            changes[key] = value
    changes.update(extra or {})
    if getattr(args, "env", None):
        changes["env.id"] = args.env
    if getattr(args, "steps", None) is not None:
        changes["run.steps"] = args.steps
    if getattr(args, "seed", None) is not None:
        changes["run.seed"] = changes["env.seed"] = args.seed
    changes.update(parse_override(text) for text in getattr(args, "overrides", []))
    return load_config(getattr(args, "preset", None) or ["default"], changes, base=base)
