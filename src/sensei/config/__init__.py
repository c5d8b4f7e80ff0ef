"""Typed configuration: the schema, named presets as data, typed changes, validation, YAML in run folders.

A config is plain data. ``load_config(presets, changes)`` builds one from named presets
(``presets.yaml``) and typed changes ``{"section.key": value}`` (the command line's
``section.key=value`` texts are read into typed values once, by :func:`parse_override`), checks
every value against its field's type and range, fills model sizes from ``agent.size`` and
returns a :class:`Config`. ``save_config`` writes the resolved config as YAML into a run folder.

The modules, each one job: :mod:`~sensei.config.schema` (the dataclasses; help text and range in
each field's metadata), :mod:`~sensei.config.presets` (``presets.yaml``), :mod:`~sensei.config.values`
(type checks, command-line text), :mod:`~sensei.config.loader`, :mod:`~sensei.config.validate`,
:mod:`~sensei.config.serialize` (YAML and diffs), :mod:`~sensei.config.helptext`
and :mod:`~sensei.config.behaviors` (the behaviour table); the argparse glue is :mod:`sensei.cli.args`.
Nothing here imports torch or the agent.
"""

from sensei.config.helptext import field_help, keys_help
from sensei.config.loader import (
    Changes,
    apply_changes,
    apply_presets,
    from_dict,
    load_config,
    resolve_sizes,
    set_key,
    typed_changes,
)
from sensei.config.presets import PRESETS
from sensei.config.schema import (
    SIZES,
    TRAINING_SECTIONS,
    AgentConfig,
    AnnotateConfig,
    BaselineConfig,
    BehaviorConfig,
    Config,
    DistillConfig,
    EnvConfig,
    MotifConfig,
    PipelineConfig,
    ReplayConfig,
    RunConfig,
    all_keys,
    setting,
)
from sensei.config.serialize import changed_keys, describe_changes, flat_dict, read_config, save_config, to_dict
from sensei.config.validate import ranges, validate
from sensei.config.values import coerce, parse_override, parse_value

__all__ = [
    "PRESETS", "SIZES", "TRAINING_SECTIONS",
    "AgentConfig", "AnnotateConfig", "BaselineConfig", "BehaviorConfig", "Changes", "Config", "DistillConfig",
    "EnvConfig", "MotifConfig", "PipelineConfig", "ReplayConfig", "RunConfig",
    "all_keys", "apply_changes", "apply_presets", "changed_keys", "coerce",
    "describe_changes", "field_help", "flat_dict", "from_dict", "keys_help", "load_config", "parse_override",
    "parse_value", "ranges", "read_config", "resolve_sizes", "save_config", "set_key", "setting", "to_dict",
    "typed_changes", "validate",
]
