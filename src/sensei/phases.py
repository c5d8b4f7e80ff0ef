"""One Python function per phase of the method; the CLI and :mod:`sensei.stages` are thin layers over these.

Every phase has one shape, ``phase(run_dir, cfg=None, *, keywords) -> result`` (the results live in
:mod:`sensei.results`), works in a run folder and resumes when called again on the same folder::

    collect(run_dir, cfg)                D_init with Plan2Explore              -> RunResult
    annotate(run_dir, annotator=...)     label pairs of a run's replay         -> AnnotateResult
    distill(run_dir)                     train R_psi on the labels             -> TrainResult (RUN/motif)
    explore(run_dir, cfg, motif=...)     SENSEI (or motif / fixed) with R_psi  -> RunResult
    train(run_dir, cfg, behavior=...)    any behaviour (dreamer, p2e, random, ...) -> RunResult
    finetune(run_dir, steps=...)         a downstream task from an explored world model -> RunResult

The multi-stage phases (``pipeline``, ``demo``, ``reannotate``) compose these in :mod:`sensei.stages`.
``cfg`` is a :class:`Config` (None: the defaults, or the folder's saved config for ``finetune``).
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path
from typing import Any

from sensei import paths
from sensei.baselines import train_baseline
from sensei.config import (
    AnnotateConfig,
    Changes,
    Config,
    DistillConfig,
    apply_changes,
    load_config,
    read_config,
    typed_changes,
)
from sensei.config.behaviors import SEMANTIC_BEHAVIORS, behavior_spec
from sensei.errors import ConfigError, SenseiError
from sensei.labeling.session import run_annotation
from sensei.results import AnnotateResult, ReannotateResult, RunResult, TrainResult

#: A run folder as the phases take it.
Folder = str | PathLike[str]


def check_call(phase: str, run_dir: Any, cfg: Any = None, cfg_types: tuple[type, ...] = (Config,)) -> Path:
    """``run_dir`` as a Path; a TypeError naming the call shape when the arguments are not a folder and a
    config (e.g. ``collect(cfg, run_dir)``, the order before the phases took ``run_dir`` first)."""
    shape = f"sensei.{phase}(run_dir, cfg=None, *, ...)"
    if not isinstance(run_dir, (str, PathLike)):
        hint = (f"; the order is run_dir first: {phase}(run_dir, cfg)" if isinstance(run_dir, (Config, *cfg_types))
                else "")
        raise TypeError(f"{shape}: run_dir must be a folder path (str or Path), got {type(run_dir).__name__}{hint}")
    if cfg is not None and not isinstance(cfg, cfg_types):
        names = " or ".join(t.__name__ for t in cfg_types)
        hint = "; pass the other arguments by keyword" if not isinstance(cfg, (str, PathLike)) else ""
        raise TypeError(f"{shape}: cfg must be a {names} or None, got {type(cfg).__name__} {cfg!r}{hint}")
    return Path(run_dir)


def _or_defaults(cfg: Config | None) -> Config:
    return cfg if cfg is not None else load_config()


def _run(cfg: Config, run_dir: Path, kind: str, **trainer_kw: Any) -> RunResult:
    from sensei.run import TrainingRun  # torch: loaded when a phase runs, not on `import sensei`

    counters = TrainingRun(cfg, run_dir, kind=kind, **trainer_kw).run()
    return RunResult(run_dir, counters["env_steps"], counters["updates"], counters["episodes"])


def train(run_dir: Folder, cfg: Config | None = None, *, behavior: str | None = None,
          steps: int | None = None) -> RunResult:
    """Train an agent with ``behavior`` (default ``cfg.behavior.name``) for ``steps`` env steps
    (default ``run.steps``)."""
    folder = check_call("train", run_dir, cfg)
    changes: dict[str, Any] = {}
    if behavior is not None:
        changes["behavior.name"] = behavior
    if steps is not None:
        changes["run.steps"] = steps
    cfg = apply_changes(_or_defaults(cfg), changes) if changes else _or_defaults(cfg)
    if behavior_spec(cfg.behavior.name).model_free:  # ppo, rnd: Stable-Baselines3 runs its own loop
        counters = train_baseline(cfg, folder, kind="train")
        return RunResult(folder, counters["env_steps"], counters["updates"], counters["episodes"])
    return _run(cfg, folder, "train")


def collect(run_dir: Folder, cfg: Config | None = None, *, steps: int | None = None) -> RunResult:
    """Phase 1: collect the initial dataset D_init with Plan2Explore (a p2e run marked as D_init)."""
    folder = check_call("collect", run_dir, cfg)
    changes: dict[str, Any] = {"behavior.name": "p2e", "run.initial_dataset": True}
    if steps is not None:
        changes["run.steps"] = steps
    return _run(apply_changes(_or_defaults(cfg), changes), folder, "collect")


def explore(run_dir: Folder, cfg: Config | None = None, *, motif: Folder, behavior: str = "sensei",
            steps: int | None = None) -> RunResult:
    """Phase 4: explore with a behaviour that needs R_psi (``sensei``, ``motif``, ``fixed``) from ``motif``."""
    folder = check_call("explore", run_dir, cfg)
    if behavior not in SEMANTIC_BEHAVIORS:
        raise ConfigError(f"explore needs a behaviour that uses R_psi ({', '.join(SEMANTIC_BEHAVIORS)}), "
                          f"got {behavior!r}; use `sensei train --behavior {behavior}`")
    motif = Path(motif)
    if not (motif / paths.MOTIF_METADATA_FILE).exists():
        inner = motif / paths.MOTIF_DIR
        found = (inner / paths.MOTIF_METADATA_FILE).exists()
        fix = (f"pass --motif {inner} (the reward model inside that run)" if found
               else "run `sensei distill` first")
        raise SenseiError(f"{motif} is not a reward model folder (no {paths.MOTIF_METADATA_FILE})", fix=fix)
    changes: dict[str, Any] = {"behavior.name": behavior, "motif.checkpoint": str(motif.resolve())}
    if steps is not None:
        changes["run.steps"] = steps
    return _run(apply_changes(_or_defaults(cfg), changes), folder, "explore")


def finetune_config(source_cfg: Config, task: str, steps: int, scratch: bool,
                    overrides: Changes | None = None) -> Config:
    """The config of a downstream run: the explored run's env and model, a fresh DreamerV3 task behaviour;
    ``overrides`` (typed, or ``key=value`` texts) go on top."""
    changes: dict[str, Any] = {"behavior.name": "dreamer", "behavior.task_policy": False, "behavior.chi": 1.0,
                               "run.task": task, "run.steps": steps, "run.initial_dataset": False,
                               "motif.checkpoint": None}
    if not scratch:
        changes["run.prefill"] = 0  # the reused replay and world model replace random prefill
    return apply_changes(source_cfg, {**changes, **dict(typed_changes(overrides))})


def finetune(run_dir: Folder, cfg: Config | None = None, *, steps: int, task: str = "reward", scratch: bool = False,
             out: Folder | None = None, overrides: Changes | None = None) -> RunResult:
    """Phase 5: learn ``task`` with DreamerV3 from the world model and replay of the explored ``run_dir``
    (``scratch``: the same DreamerV3 from scratch, the baseline). ``cfg``: the explored run's config
    (default: the one saved in ``run_dir``). Output in ``out`` (default ``RUN_DIR/finetune-TASK[-scratch]``)."""
    source = check_call("finetune", run_dir, cfg)
    if not (source / paths.CONFIG_FILE).exists():
        raise SenseiError(f"{source} is not a run folder (no {paths.CONFIG_FILE}); "
                          "pass the folder of an explore/train run")
    source_cfg = cfg if cfg is not None else read_config(source / paths.CONFIG_FILE)
    cfg = finetune_config(source_cfg, task, steps, scratch, overrides)
    target = Path(out) if out else source / paths.finetune_dir_name(task, scratch)
    if scratch:
        return _run(cfg, target, "finetune-scratch")
    return _run(cfg, target, "finetune", init_from=source.resolve(), replay_sources=(source.resolve(),))


def section_changes(phase: str, section: str, overrides: Changes | None,
                    **named: Any) -> dict[str, Any]:
    """Typed ``{section.key: value}`` changes: ``overrides`` (typed, or ``key=value`` texts; only keys of
    ``section``), then the ``named`` keywords that are not None on top."""
    changes = dict(typed_changes(overrides))
    for key in changes:
        if not key.startswith(f"{section}."):
            raise ConfigError(f"{phase} overrides take {section}.* keys only, got {key!r}")
    return {**changes, **{f"{section}.{k}": v for k, v in named.items() if v is not None}}


def _annotate_config(cfg: Config | AnnotateConfig | None, changes: dict[str, Any]) -> AnnotateConfig:
    base = cfg.annotate if isinstance(cfg, Config) else cfg
    wrapper = Config(annotate=base if base is not None else AnnotateConfig())  # load_config copies it
    return apply_changes(wrapper, changes).annotate


def annotate(run_dir: Folder, cfg: Config | AnnotateConfig | None = None, *, env: str | None = None,
             annotator: str | None = None, job: str | None = None, pairs: int | None = None,
             views: list[str] | None = None, model: str | None = None, prompt: str | None = None,
             base_url: str | None = None, concurrency: int | None = None, progress: bool | None = None,
             overrides: Changes | None = None) -> AnnotateResult:
    """Phase 2: sample pairs from ``run_dir``'s replay and label them. The keywords (None: the config's value)
    and ``overrides`` (any other ``annotate.*`` key) go on top of ``cfg``'s annotate section. Re-running
    resumes; asking for more pairs extends the job."""
    folder = check_call("annotate", run_dir, cfg, (Config, AnnotateConfig))
    changes = section_changes("annotate", "annotate", overrides, annotator=annotator, job=job, pairs=pairs,
                              views=views, model=model, prompt=prompt, base_url=base_url, concurrency=concurrency,
                              progress=progress)
    return run_annotation(folder, _annotate_config(cfg, changes), env_id=env)


def distill(run_dir: Folder, cfg: Config | DistillConfig | None = None, *, labels: list[Folder] | None = None,
            out: Folder | None = None, grid: bool = False, workers: int = 1, progress: bool = True,
            epochs: int | None = None, batch_size: int | None = None, lr: float | None = None,
            overrides: Changes | None = None) -> TrainResult:
    """Phase 3: train R_psi on the label store(s) of ``run_dir`` (or ``labels``) into ``out``
    (default ``RUN_DIR/motif``); ``epochs``, ``batch_size``, ``lr`` (None: the config's) and ``overrides``
    (any other ``distill.*`` key) go on top of ``cfg``'s distill section. Returns the training result."""
    from sensei.motif.distill import distill as distill_rewards  # torch: loaded when the phase runs

    folder = check_call("distill", run_dir, cfg, (Config, DistillConfig))
    changes = section_changes("distill", "distill", overrides, epochs=epochs, batch_size=batch_size, lr=lr)
    base = cfg.distill if isinstance(cfg, Config) else cfg
    wrapper = Config(distill=base if base is not None else DistillConfig())  # load_config copies it
    resolved = apply_changes(wrapper, changes)
    return distill_rewards(folder, labels, out, resolved.distill, grid=grid, workers=workers, progress=progress)


#: Every phase of this module by name, for callers that pick one by its name (a spec's stage, a worker).
PHASES = {"collect": collect, "annotate": annotate, "distill": distill, "explore": explore, "train": train,
          "finetune": finetune}

__all__ = ["PHASES", "AnnotateResult", "ReannotateResult", "RunResult", "TrainResult", "annotate", "check_call",
           "collect", "distill", "explore", "finetune", "finetune_config", "section_changes", "train"]
