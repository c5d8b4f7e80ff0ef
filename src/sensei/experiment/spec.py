"""The experiment spec: a YAML file naming methods x seeds x envs (x variants) and their sizes.

Example (every key but ``envs``, ``methods`` and ``steps`` has a default)::

    envs: [minigrid:DoorKey-5x5]
    methods: [sensei, sensei@authors, p2e, motif, random, ppo, rnd]   # BEHAVIOR@LABEL: a labelled copy
    seeds: [0, 1, 2]
    steps: 50000                     # exploration env steps per trial
    presets: [tiny]                  # config presets of every training run
    overrides: [env.max_steps=100]   # --set for every training run
    method_overrides: {ppo: [baseline.n_steps=256], sensei@authors: [behavior.variant=authors]}
    variants: {base: [], q80: [behavior.quantile=0.8]}   # the optional overrides axis
    collect_steps: 20000             # shared stage: D_init by Plan2Explore, per env and seed
    annotator: oracle                # shared stage: annotation
    pairs: 5000
    annotate: {views: [main]}        # further annotate.* config keys (`sensei config --keys`)
    distill_epochs: 20               # shared stage: R_psi
    distill: {batch_size: 64}        # further distill.* config keys
    finetune_steps: 20000            # 0: no downstream finetuning
    task: reward
    cpus_per_trial: 1                # torch threads of each trial (and its Ray CPUs on Ray)
    retries: 1                       # a failed trial is retried this often, then reported
    out: results/doorkey             # relative to the spec file (or ~/...); default: next to it, named as it
    shared_from: results/other       # optional: another experiment's folder whose finished shared stages
                                     # (same settings) this one reads instead of making its own

A method is a behaviour (``sensei.agent.behaviors.BEHAVIOR_TABLE``) or ``BEHAVIOR@LABEL``, the same
behaviour as a method of its own (its ``method_overrides`` entry says how it differs), e.g.
SENSEI's two switches side by side without multiplying every other method by a variant.

The shared stages use ``presets`` and ``overrides`` only (not the method or variant ones),
so every method and variant of one env and seed explores with the same R_psi.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import yaml

from sensei.config import load_config
from sensei.config.behaviors import BEHAVIOR_TABLE, BEHAVIORS, SEMANTIC_BEHAVIORS
from sensei.envs.base import split_id
from sensei.errors import ConfigError

#: Methods whose exploration needs R_psi (the shared collect -> annotate -> distill stages).
SEMANTIC_METHODS = SEMANTIC_BEHAVIORS
#: Methods without a world model: nothing to finetune from.
MODEL_FREE_METHODS = tuple(name for name, entry in BEHAVIOR_TABLE.items() if entry.model_free)


@dataclass
class ExperimentSpec:
    """What ``sensei experiment`` runs; see the module docstring for the YAML form."""

    envs: list[str]
    methods: list[str]
    steps: int
    seeds: list[int] = field(default_factory=lambda: [0])
    presets: list[str] = field(default_factory=lambda: ["default"])
    overrides: list[str] = field(default_factory=list)
    method_overrides: dict[str, list[str]] = field(default_factory=dict)
    variants: dict[str, list[str]] = field(default_factory=lambda: {"base": []})
    collect_steps: int = 5000
    annotator: str = "oracle"
    annotate: dict[str, Any] = field(default_factory=dict)
    pairs: int = 2000
    distill_epochs: int = 10
    distill: dict[str, Any] = field(default_factory=dict)
    finetune_steps: int = 0
    task: str = "reward"
    cpus_per_trial: int = 1
    retries: int = 1
    out: Optional[str] = None
    shared_from: Optional[str] = None  # as load_spec resolves it: an absolute path

    def needs_shared(self) -> bool:
        """Whether any method explores with R_psi."""
        return any(method_behavior(m) in SEMANTIC_METHODS for m in self.methods)


def method_behavior(method: str) -> str:
    """The behaviour a method runs: ``sensei@authors`` -> ``sensei``."""
    return method.split("@", 1)[0]


_INTS = ("steps", "collect_steps", "pairs", "distill_epochs", "finetune_steps", "cpus_per_trial", "retries")
_LISTS = ("envs", "methods", "seeds", "presets", "overrides")
#: Config keys of the shared stages that the spec sets itself, and the spec key that sets each.
_OWN_KEYS = {"annotate": {"annotator": "annotator", "pairs": "pairs", "seed": "seeds", "progress": None},
             "distill": {"epochs": "distill_epochs", "seed": "seeds", "progress": None}}
#: The removed raw-flag keys and their replacements.
_OLD_KEYS = {"annotate_args": "annotate", "distill_args": "distill"}


def stage_settings(spec: ExperimentSpec, section: str) -> dict[str, Any]:
    """The spec's ``annotate``/``distill`` mapping, checked and typed by :func:`sensei.config.load_config`."""
    given = getattr(spec, section)
    if not isinstance(given, dict):
        raise ConfigError(f"spec: {section} maps {section}.* config keys to values, e.g. "
                          f"{section}: {{{'model: gpt-4o' if section == 'annotate' else 'batch_size: 64'}}}, "
                          f"got {given!r}")
    for key in given:
        if key in _OWN_KEYS[section]:
            owner = _OWN_KEYS[section][key]
            fix = f"use the spec's {owner!r}" if owner else "the experiment sets it"
            raise ConfigError(f"spec: {section}.{key} cannot be set in {section}: ({fix})")
    cfg = getattr(load_config([], {f"{section}.{k}": v for k, v in given.items()}), section)
    return {key: getattr(cfg, key) for key in given}


def _check(spec: ExperimentSpec) -> ExperimentSpec:
    for name in _INTS:
        if not isinstance(getattr(spec, name), int) or isinstance(getattr(spec, name), bool):
            raise ConfigError(f"spec: {name} must be an integer, got {getattr(spec, name)!r}")
    for name in _LISTS:
        if not isinstance(getattr(spec, name), list):
            raise ConfigError(f"spec: {name} must be a list like [a, b], got {getattr(spec, name)!r}")
    if not all(isinstance(s, int) for s in spec.seeds):
        raise ConfigError(f"spec: seeds must be integers, got {spec.seeds}")
    for method in spec.methods:
        if not isinstance(method, str) or method_behavior(method) not in BEHAVIORS or method.endswith("@") \
                or "/" in method:
            close = difflib.get_close_matches(str(method), BEHAVIORS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"spec: unknown method {method!r} (known: {', '.join(BEHAVIORS)}, or "
                              f"BEHAVIOR@LABEL such as sensei@authors){hint}")
    for method in spec.method_overrides:
        if method not in spec.methods:
            raise ConfigError(f"spec: method_overrides names {method!r}, which is not in methods {spec.methods}")
    for env in spec.envs:
        split_id(env)
    if not spec.envs or not spec.methods or not spec.seeds:
        raise ConfigError("spec: envs, methods and seeds must each list at least one entry")
    if len(set(spec.seeds)) != len(spec.seeds) or len(set(spec.methods)) != len(spec.methods):
        raise ConfigError("spec: seeds and methods must not repeat")
    if not spec.variants or any(not isinstance(v, list) for v in spec.variants.values()):
        raise ConfigError("spec: variants maps a name to a list of key=value overrides, e.g. {base: []}")
    if spec.steps < 1 or spec.cpus_per_trial < 1 or spec.retries < 0 or spec.finetune_steps < 0:
        raise ConfigError("spec: steps and cpus_per_trial must be >= 1, retries and finetune_steps >= 0")
    if spec.needs_shared() and (spec.collect_steps < 1 or spec.pairs < 1):
        raise ConfigError("spec: collect_steps and pairs must be >= 1 for sensei, motif or fixed")
    for section in _OWN_KEYS:
        stage_settings(spec, section)
    _check_overrides(spec)
    return spec


def _check_overrides(spec: ExperimentSpec) -> None:
    """The presets and ``overrides`` every trial shares, resolved now: a bad value fails here, before any trial starts
    (a method's or variant's own overrides fail that trial only, reported in the summary)."""
    if not all(isinstance(x, str) for x in [*spec.presets, *spec.overrides]):
        raise ConfigError(f"spec: presets and overrides are lists of names and KEY=VALUE strings, got "
                          f"{spec.presets} and {spec.overrides}")
    try:
        load_config(spec.presets, spec.overrides)
    except ConfigError as err:
        raise ConfigError(f"spec: presets/overrides: {err}") from err


def load_spec(path: str | Path) -> ExperimentSpec:
    """Read and check a spec YAML; unknown keys are errors that name the closest valid one."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"experiment spec {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{path} is not valid YAML{where}: {problem}; fix the spec's syntax") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must be a YAML mapping (envs: [...], methods: [...], steps: N, ...)")
    names = [f.name for f in dataclasses.fields(ExperimentSpec)]
    for key in data:
        if key in _OLD_KEYS:
            new = _OLD_KEYS[key]
            key_value = ("model", "gpt-4o") if new == "annotate" else ("lr", "0.0003")
            raise ConfigError(f"{path}: {key} (raw `sensei {new}` flags) is gone; give {new}.* config keys as a "
                              f"mapping instead, e.g. {new}: {{{key_value[0]}: {key_value[1]}}} "
                              f"for --set {new}.{key_value[0]}={key_value[1]}")
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f" (keys: {', '.join(names)})"
            raise ConfigError(f"{path}: unknown key {key!r}{hint}")
    missing = [k for k in ("envs", "methods", "steps") if k not in data]
    if missing:
        raise ConfigError(f"{path}: missing {', '.join(missing)} (e.g. envs: [minigrid:DoorKey-5x5], "
                          "methods: [sensei, p2e], steps: 5000)")
    if isinstance(data.get("variants"), list):
        raise ConfigError(f"{path}: variants maps a name to overrides, e.g. variants: {{base: [], q80: [...]}}")
    try:
        spec = ExperimentSpec(**data)
    except TypeError as err:
        raise ConfigError(f"{path}: {err}") from err
    if spec.shared_from is not None:  # like out: relative to the spec file, ~ expanded
        shared = _beside(path, str(spec.shared_from)).resolve()
        if shared == output_dir(spec, path).resolve():
            raise ConfigError(f"{path}: shared_from is this experiment's own folder; leave it out")
        spec.shared_from = str(shared)
    return _check(spec)


def output_dir(spec: ExperimentSpec, spec_path: str | Path) -> Path:
    """The experiment's folder: ``out`` (``~`` expanded) relative to the spec file, else the spec's name beside it."""
    spec_path = Path(spec_path).resolve()
    return _beside(spec_path, spec.out) if spec.out else spec_path.parent / spec_path.stem


def _beside(spec_path: str | Path, folder: str) -> Path:
    """A folder the spec names (``out``, ``shared_from``): ``~`` expanded, relative to the spec file's folder."""
    found = Path(folder).expanduser()
    return found if found.is_absolute() else Path(spec_path).resolve().parent / found
