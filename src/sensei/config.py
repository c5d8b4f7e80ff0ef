"""Typed configuration: dataclasses, model-size presets, named presets, dotted overrides.

A config is plain data. ``load_config(preset, overrides)`` builds one from a named preset
and ``section.key=value`` strings (the CLI's ``--set``), validates every value against the
field's type, fills model sizes from ``agent.size`` and returns a :class:`Config`.
``save_config`` writes the resolved config as YAML into a run folder.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import yaml

from sensei.errors import ConfigError


@dataclass
class EnvConfig:
    """Which environment, how many copies, and what is stored per step."""

    id: str = "minigrid:DoorKey-5x5"
    num_envs: int = 1
    parallel: bool = False  # run each env copy in its own subprocess
    seed: int = 0
    max_steps: Optional[int] = None  # episode length; None keeps the env's own default
    kwargs: dict = field(default_factory=dict)  # passed to the env family's constructor


@dataclass
class AgentConfig:
    """DreamerV3 world model, actor-critic and Plan2Explore ensemble (2023 spec)."""

    size: Literal["debug", "tiny", "S", "M", "L"] = "debug"
    # Filled from ``size`` when left at None (see SIZES).
    deter: Optional[int] = None
    units: Optional[int] = None
    layers: Optional[int] = None
    cnn_depth: Optional[int] = None
    stoch: int = 32
    classes: int = 32
    unimix: float = 0.01
    bins: int = 255
    free_nats: float = 1.0
    dyn_scale: float = 0.5
    rep_scale: float = 0.1
    image_loss: Literal["mse"] = "mse"
    model_lr: float = 1e-4
    model_eps: float = 1e-8
    model_grad_clip: float = 1000.0
    actor_lr: float = 3e-5
    critic_lr: float = 3e-5
    ac_eps: float = 1e-5
    ac_grad_clip: float = 100.0
    horizon: int = 15
    discount: float = 0.997  # 1 - 1/333, DreamerV3
    lambda_: float = 0.95
    entropy: float = 3e-4
    slow_critic_fraction: float = 0.02
    slow_critic_every: int = 1
    retnorm_low: float = 5.0
    retnorm_high: float = 95.0
    retnorm_decay: float = 0.99
    ensemble_size: int = 8
    ensemble_units: Optional[int] = None
    ensemble_layers: int = 2
    ensemble_lr: float = 3e-4
    batch_size: int = 16
    batch_length: int = 64
    train_ratio: float = 512.0  # replayed steps per policy step
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: Optional[int] = None  # torch intra-op threads; None keeps torch's default
    precision: Literal["fp32", "bf16"] = "fp32"
    compile: bool = False  # torch.compile the train step (GPU runs only; slow to compile on CPU)
    channels_last: bool = True  # NHWC convolutions (about 12% faster on CPU)
    actor_grad_cont: Literal["backprop", "reinforce"] = "backprop"  # actor gradient for continuous actions
    task_heads: list = field(default_factory=list)  # extra twohot heads predicting batch[name] (stop-gradient)


SIZES: dict[str, dict[str, int]] = {
    "debug": dict(deter=64, units=64, layers=1, cnn_depth=8, ensemble_units=64),
    "tiny": dict(deter=256, units=256, layers=2, cnn_depth=16, ensemble_units=256),
    "S": dict(deter=512, units=512, layers=2, cnn_depth=32, ensemble_units=512),
    "M": dict(deter=1024, units=640, layers=3, cnn_depth=48, ensemble_units=640),
    "L": dict(deter=2048, units=768, layers=4, cnn_depth=64, ensemble_units=768),
}

BEHAVIORS = ("random", "dreamer", "p2e", "sensei", "motif", "fixed", "ppo", "rnd")


@dataclass
class BehaviorConfig:
    """What the acting policy maximises. Symbols as in the paper's eq. r_expl (full form)."""

    name: Literal["random", "dreamer", "p2e", "sensei", "motif", "fixed", "ppo", "rnd"] = "p2e"
    chi: float = 0.0  # weight of the task reward r in the exploration reward
    beta: float = 1.0  # p2e: weight of r_dis  (r_expl = chi * r + beta * r_dis)
    alpha_explore: float = 0.3
    beta_explore: float = 1.0
    alpha_go: float = 1.0
    beta_go: float = 0.1
    quantile: float = 0.9  # k of Q_k
    quantile_ema: float = 0.99
    switch_on: Literal["reward", "return"] = "return"
    task_policy: bool = False  # also train a task (dreamer) policy on the same world model


@dataclass
class ReplayConfig:
    """The on-disk replay: what is kept and how the annotation frames are sampled."""

    capacity: Optional[int] = None  # steps kept for sampling; None keeps everything
    chunk: int = 256  # steps per file written to disk
    frame_every: int = 1  # keep the high-resolution annotation frames of every k-th step
    recent_fraction: float = 0.0  # share of each batch drawn from the newest chunks


@dataclass
class MotifConfig:
    """The distilled semantic reward R_psi used during exploration."""

    checkpoint: Optional[str] = None  # folder written by `sensei distill`
    normalize: bool = True  # standardise r_sem with the checkpoint's reward statistics


@dataclass
class RunConfig:
    """The outer loop: length, logging, evaluation and checkpoints."""

    steps: int = 1000  # environment steps (summed over parallel envs)
    prefill: int = 256  # random steps before training starts
    log_every: int = 200
    eval_every: int = 0  # 0 disables evaluation episodes
    eval_episodes: int = 1
    checkpoint_every: int = 500
    seed: int = 0
    progress: bool = True
    initial_dataset: bool = False  # marks the replay as D_init (set by `sensei collect`)
    task: str = "reward"  # the task reward: "reward" = the env's reward, else info["task_rewards"][task]


@dataclass
class BaselineConfig:
    """Model-free baselines from Stable-Baselines3 (``behavior.name`` = ppo | rnd; see sensei.baselines).

    PPO defaults are SB3's Atari settings; RND follows Burda et al. 2018 (target and predictor
    nets, observations whitened and clipped, r_int divided by a running std of discounted
    intrinsic returns). The PPO reward of ``rnd`` is ``rnd_ext_coef * r + rnd_int_coef * r_int``;
    the SENSEI paper's RND baseline (Suppl., baselines) uses the intrinsic reward only.
    """

    n_steps: int = 128  # rollout length per env copy between PPO updates
    batch_size: int = 256  # PPO (and RND predictor) minibatch
    n_epochs: int = 4
    learning_rate: float = 2.5e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.1
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    cnn_features: int = 256  # output width of the policy's NatureCNN on the 64x64 image
    use_vector: bool = True  # also feed obs["vector"] (when the env has one) to the policy
    rnd_ext_coef: float = 0.0  # weight of the task reward r (RND paper: 2.0)
    rnd_int_coef: float = 1.0  # weight of the normalised intrinsic reward r_int
    rnd_gamma: float = 0.99  # discount of the intrinsic returns whose running std normalises r_int
    rnd_episodic: bool = False  # PPO sees episode ends (RND paper: the intrinsic return runs on across them)
    rnd_lr: float = 1e-4
    rnd_features: int = 512  # output width of the target and predictor nets
    rnd_update_proportion: float = 1.0  # share of each rollout's steps the predictor trains on
    rnd_obs_clip: float = 5.0  # whitened observations are clipped to +-this


@dataclass
class Config:
    """The whole resolved configuration of a run."""

    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    motif: MotifConfig = field(default_factory=MotifConfig)
    run: RunConfig = field(default_factory=RunConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)


# Named presets: dotted overrides applied on top of the defaults. Paper values from the
# hyperparameter table (KeyRoom / KeyChest); CPU presets shrink the model and the run.
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "debug": {
        "agent.size": "debug",
        "agent.batch_size": 4,
        "agent.batch_length": 16,
        "agent.train_ratio": 32,
        "agent.ensemble_size": 4,
        "agent.horizon": 8,
        "run.prefill": 64,
        "run.checkpoint_every": 200,
        "run.log_every": 100,
    },
    "tiny": {
        "agent.size": "tiny",
        "agent.batch_size": 16,
        "agent.batch_length": 64,
        "agent.train_ratio": 64,
    },
    "keyroom": {
        "env.id": "minihack:KeyRoom-S15",
        "agent.size": "S",
        "agent.train_ratio": 512,
        "behavior.name": "sensei",
        "behavior.quantile": 0.90,
        "behavior.chi": 0.0,
        "behavior.alpha_explore": 0.3,
        "behavior.beta_explore": 1.0,
        "behavior.alpha_go": 1.0,
        "behavior.beta_go": 0.1,
        "run.steps": 500_000,
    },
    "keychest": {
        "env.id": "minihack:KeyChest",
        "agent.size": "S",
        "agent.train_ratio": 512,
        "behavior.name": "sensei",
        "behavior.quantile": 0.90,
        "behavior.chi": 0.0,
        "behavior.alpha_explore": 0.25,
        "behavior.beta_explore": 1.0,
        "behavior.alpha_go": 1.0,
        "behavior.beta_go": 0.05,
        "run.steps": 500_000,
    },
}

# Robodesk's four variants (paper table, left to right): GPT-4 annotations of Plan2Explore data
# with two cameras, GPT-4 with the right camera only, the oracle on Plan2Explore data, the
# oracle on CEE-US data. The Robodesk and Pokemon env families are not implemented yet; these
# presets carry the paper's exploration hyperparameters for when they are.
for _name, (_quantile, _alpha_explore) in {
    "robodesk-gpt4-2cam": (0.75, 0.1), "robodesk-gpt4-right": (0.85, 0.1),
    "robodesk-oracle-p2x": (0.75, 0.05), "robodesk-oracle-ceeus": (0.80, 0.01),
}.items():
    PRESETS[_name] = {
        "env.id": "robodesk:desk", "env.max_steps": 250, "agent.size": "M", "agent.train_ratio": 512,
        "behavior.name": "sensei", "behavior.quantile": _quantile, "behavior.chi": 0.0,
        "behavior.alpha_explore": _alpha_explore, "behavior.beta_explore": 1.0,
        "behavior.alpha_go": 1.0, "behavior.beta_go": 0.0, "run.steps": 1_000_000,
    }
PRESETS["pokemon"] = {
    "env.id": "pokemon:red", "agent.size": "L", "agent.train_ratio": 512, "behavior.name": "sensei",
    "behavior.quantile": 0.6, "behavior.chi": 1.0, "behavior.alpha_explore": 0.025,
    "behavior.beta_explore": 0.5, "behavior.alpha_go": 0.5, "behavior.beta_go": 0.1,
    "behavior.beta": 0.5,  # the Plan2Explore baseline there: r + 0.5 r_dis (paper)
    "run.steps": 750_000,
}
# CPU-sized versions of the MiniHack presets and a MiniGrid one with the same SENSEI weights.
PRESETS["keyroom-tiny"] = {**PRESETS["keyroom"], **PRESETS["tiny"], "run.steps": 50_000}
PRESETS["keychest-tiny"] = {**PRESETS["keychest"], **PRESETS["tiny"], "run.steps": 50_000}
PRESETS["minigrid-tiny"] = {**PRESETS["keychest"], **PRESETS["tiny"], "env.id": "minigrid:DoorKey-5x5",
                            "env.max_steps": 100, "run.steps": 20_000}


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def coerce(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against the dataclass field type ``tp``; convert strings from the CLI."""
    inner, optional = _unwrap_optional(tp)
    if optional and isinstance(value, str) and value.strip() in ("null", "None", "~"):
        value = None
    if isinstance(value, str) and inner is not str:
        parsed = yaml.safe_load(value) if value.strip() else value
        value = parsed
    if isinstance(value, str) and inner in (int, float):
        try:
            value = float(value)
        except ValueError:
            pass
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required (got null)")
    origin = typing.get_origin(inner)
    if origin is Literal:
        choices = typing.get_args(inner)
        if value not in choices:
            close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(str, choices))}{hint}")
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
    if inner is list or origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list like [a, b], got {value!r}")
        return value
    if inner is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping like {{a: 1}}, got {value!r}")
        return value
    return value


def all_keys(cfg: Config | None = None) -> list[str]:
    """Every valid dotted key, e.g. ``agent.deter``."""
    cfg = cfg or Config()
    return [
        f"{section.name}.{f.name}"
        for section in dataclasses.fields(cfg)
        for f in dataclasses.fields(getattr(cfg, section.name))
    ]


def set_key(cfg: Config, key: str, value: Any) -> None:
    """Set one dotted key in place, validating it; ``env.kwargs.foo=1`` sets a kwarg."""
    parts = key.split(".")
    if len(parts) >= 3 and parts[0] == "env" and parts[1] == "kwargs":
        cfg.env.kwargs[".".join(parts[2:])] = yaml.safe_load(value) if isinstance(value, str) else value
        return
    if len(parts) != 2 or not hasattr(cfg, parts[0]) or parts[1] not in {
        f.name for f in dataclasses.fields(getattr(cfg, parts[0]))
    }:
        close = difflib.get_close_matches(key, all_keys(cfg), n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else "; `sensei config --keys` lists them"
        raise ConfigError(f"unknown config key {key!r}{hint}")
    section = getattr(cfg, parts[0])
    ftype = typing.get_type_hints(type(section))[parts[1]]
    setattr(section, parts[1], coerce(value, ftype, key))


def parse_override(text: str) -> tuple[str, str]:
    """Split ``key=value``; a missing ``=`` is a clear error."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value, e.g. agent.size=tiny")
    key, value = text.split("=", 1)
    return key.strip(), value


def resolve_sizes(cfg: Config) -> Config:
    """Fill the model dimensions left at None from ``agent.size``."""
    preset = SIZES[cfg.agent.size]
    for name, value in preset.items():
        if getattr(cfg.agent, name) is None:
            setattr(cfg.agent, name, value)
    return cfg


def validate(cfg: Config) -> Config:
    """Cross-field checks that a single field's type cannot express."""
    a, b = cfg.agent, cfg.behavior
    if cfg.env.num_envs < 1:
        raise ConfigError("env.num_envs must be >= 1")
    if not 0.0 < b.quantile < 1.0:
        raise ConfigError(f"behavior.quantile must lie in (0, 1), got {b.quantile}")
    if not 0.0 <= b.quantile_ema < 1.0:
        raise ConfigError(f"behavior.quantile_ema must lie in [0, 1), got {b.quantile_ema}")
    if a.batch_length < 2:
        raise ConfigError("agent.batch_length must be >= 2")
    if a.ensemble_size < 2:
        raise ConfigError("agent.ensemble_size must be >= 2 (disagreement needs two members)")
    if cfg.replay.frame_every < 1:
        raise ConfigError("replay.frame_every must be >= 1")
    return cfg


def load_config(preset: str | list[str] = "default", overrides: list[str] | None = None,
                base: Config | None = None) -> Config:
    """Build a config from preset name(s) (applied left to right) and ``key=value`` overrides."""
    cfg = base if base is not None else Config()
    names = [preset] if isinstance(preset, str) else list(preset)
    for name in names:
        if name not in PRESETS:
            close = difflib.get_close_matches(name, list(PRESETS), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"unknown preset {name!r} (known: {', '.join(PRESETS)}){hint}")
        for key, value in PRESETS[name].items():
            set_key(cfg, key, value)
    for text in overrides or []:
        set_key(cfg, *parse_override(text))
    return validate(resolve_sizes(cfg))


def to_dict(cfg: Config) -> dict:
    """The config as nested plain data."""
    return dataclasses.asdict(cfg)


def from_dict(data: dict) -> Config:
    """Rebuild a config from :func:`to_dict` output, validating every key."""
    cfg = Config()
    for section, values in (data or {}).items():
        if section not in {f.name for f in dataclasses.fields(cfg)}:
            raise ConfigError(f"unknown config section {section!r}")
        for key, value in (values or {}).items():
            set_key(cfg, f"{section}.{key}", value)
    return validate(resolve_sizes(cfg))


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    """Write the resolved config as YAML, atomically."""
    from sensei.utils import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(to_dict(cfg), sort_keys=False))


def read_config(path: str | os.PathLike) -> Config:
    """Read a config YAML written by :func:`save_config`."""
    with open(path) as fh:
        return from_dict(yaml.safe_load(fh))


def add_config_arguments(parser, env: bool = True) -> None:
    """Add ``--preset``/``--set`` (and the common shortcuts) to an argparse parser."""
    parser.add_argument("--preset", action="append", default=None, metavar="NAME",
                        help=f"named preset(s), applied in order (known: {', '.join(PRESETS)})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set agent.size=tiny (repeatable)")
    if env:
        parser.add_argument("--env", help="environment id, e.g. minigrid:DoorKey-5x5 (= env.id)")
    parser.add_argument("--steps", type=int, help="environment steps (= run.steps)")
    parser.add_argument("--seed", type=int, help="seed (= run.seed and env.seed)")


def config_from_args(args, extra: dict[str, Any] | None = None) -> Config:
    """Resolve the config named by :func:`add_config_arguments`' flags (+ ``extra`` overrides)."""
    overrides = [f"{k}={v}" for k, v in (extra or {}).items()]
    if getattr(args, "env", None):
        overrides.append(f"env.id={args.env}")
    if getattr(args, "steps", None) is not None:
        overrides.append(f"run.steps={args.steps}")
    if getattr(args, "seed", None) is not None:
        overrides += [f"run.seed={args.seed}", f"env.seed={args.seed}"]
    return load_config(args.preset or ["default"], overrides + list(args.overrides))
