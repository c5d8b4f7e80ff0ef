"""Typed values: a value checked against its field's type, and command-line text read into one.

Values travel typed (``{"run.steps": 5}``); text appears only at the command line, where
:func:`parse_override` reads ``key=value`` into the typed value once, by the key's field type.
"""

from __future__ import annotations

import re
import types
import typing
from typing import Any, Literal

import yaml

from sensei.config.schema import all_keys, field_type, find_field
from sensei.errors import ConfigError, did_you_mean

KWARGS_PREFIX = "env.kwargs."  # env.kwargs.NAME sets one constructor argument of the env family
_NULLS = ("null", "None", "~")


class _Loader(yaml.SafeLoader):
    """YAML as PyYAML reads it, except that a number with an exponent and no dot (``1e-4``) is a number."""


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"),
                              list("-+0123456789"))


def unwrap_optional(tp: Any) -> tuple[Any, bool]:
    """``(T, True)`` for ``T | None``, else ``(tp, False)``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def unknown_key(key: str) -> ConfigError:
    """The error for a dotted key no section has, naming the closest valid one."""
    hint = did_you_mean(key, all_keys(), cutoff=0.5) or "; `sensei config --keys` lists them"
    return ConfigError(f"unknown config key {key!r}{hint}")


def coerce(value: Any, tp: Any, key: str) -> Any:
    """``value`` checked against the field type ``tp`` (an int is a valid float; a tuple field takes a list)."""
    inner, optional = unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required (got null)")
    if isinstance(value, str) and inner in (int, float):
        try:  # YAML 1.1, as PyYAML reads it, leaves a number such as 1e-4 as text
            value = float(value)
        except ValueError:
            pass
    origin = typing.get_origin(inner)
    if origin is Literal:
        choices = typing.get_args(inner)
        if value not in choices:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(str, choices))}"
                              f"{did_you_mean(value, choices)}")
        return value
    if inner is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if inner is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if inner is str:
        return str(value)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or not value:
            raise ConfigError(f"{key}: expected a non-empty list like [1e-4, 1e-5], got {value!r}")
        element = typing.get_args(inner)[0]
        return tuple(coerce(v, element, key) for v in value)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list like [a, b], got {value!r}")
        return value
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping like {{a: 1}}, got {value!r}")
        return value
    return value


def parse_value(key: str, text: str) -> Any:
    """The typed value that ``text`` (the command line's ``VALUE``) stands for in ``key``.

    A text field keeps the text as written (``run.task=1`` is the task ``"1"``); an optional field
    reads ``null`` as None; every other field, and ``env.kwargs.NAME``, reads the text as YAML.
    """
    if key.startswith(KWARGS_PREFIX) and len(key) > len(KWARGS_PREFIX):
        return _yaml(key, text)
    if find_field(key) is None:
        raise unknown_key(key)
    inner, optional = unwrap_optional(field_type(key))
    if optional and text.strip() in _NULLS:
        return None
    if inner is str or not text.strip():
        return text
    return _yaml(key, text)


def _yaml(key: str, text: str) -> Any:
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as err:
        raise ConfigError(f"{key}: {text!r} is not a YAML value ({str(err).splitlines()[0]})") from err


def parse_override(text: str) -> tuple[str, Any]:
    """``"key=value"`` from the command line (``--set``) as ``(key, typed value)``."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value, e.g. agent.size=tiny")
    key, value = text.split("=", 1)
    key = key.strip()
    return key, parse_value(key, value)
