"""One Python function per phase of the method; the CLI and the pipeline are thin layers over these.

Every function works in a run folder and resumes when called again on the same folder::

    collect(cfg, run_dir)              D_init with Plan2Explore            -> RunResult
    annotate(run_dir, annotator=...)   label pairs of a run's replay       -> AnnotateResult
    distill(run_dir)                   train R_psi on the labels           -> TrainResult (RUN/motif)
    explore(cfg, run_dir, motif=...)   SENSEI (or motif / fixed) with R_psi -> RunResult
    train(cfg, run_dir, behavior=...)  any behaviour (dreamer, p2e, random, ...) -> RunResult
    finetune(run_dir, steps=...)       a downstream task from an explored world model -> RunResult
    reannotate(run_dir, steps=...)     generation 2                        -> ReannotateResult
    pipeline(cfg, root)                all of it, stage by stage           -> PipelineResult
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sensei.config import AnnotateConfig, Changes, Config, DistillConfig, load_config, typed_changes
from sensei.config.behaviors import SEMANTIC_BEHAVIORS, behavior_spec
from sensei.errors import ConfigError, SenseiError


@dataclass
class RunResult:
    """What a training-type phase (collect / train / explore / finetune) leaves: its folder and counters."""

    run_dir: Path
    env_steps: int
    updates: int
    episodes: int


@dataclass
class AnnotateResult:
    """The state of an annotation job after a call: pairs by status, requests and money spent."""

    store: Path
    done: int
    invalid: int
    pending: int
    sent: int
    failed: int
    spent: float


def _with(cfg: Config, **changes: Any) -> Config:
    """A validated copy of ``cfg`` with typed dotted-key changes, e.g. ``_with(cfg, **{"run.steps": 5})``."""
    return load_config([], changes, base=cfg)


def _run(cfg: Config, run_dir: str | Path, kind: str, **trainer_kw: Any) -> RunResult:
    from sensei.run import Trainer

    counters = Trainer(cfg, run_dir, kind=kind, **trainer_kw).run()
    return RunResult(Path(run_dir), counters["env_steps"], counters["updates"], counters["episodes"])


def train(cfg: Config, run_dir: str | Path, behavior: str | None = None, steps: int | None = None) -> RunResult:
    """Train an agent with ``behavior`` (default ``cfg.behavior.name``) for ``steps`` env steps
    (default ``run.steps``)."""
    changes: dict[str, Any] = {}
    if behavior is not None:
        changes["behavior.name"] = behavior
    if steps is not None:
        changes["run.steps"] = steps
    cfg = _with(cfg, **changes) if changes else cfg
    if behavior_spec(cfg.behavior.name).model_free:  # ppo, rnd: Stable-Baselines3 runs its own loop
        from sensei.baselines import train_baseline

        counters = train_baseline(cfg, run_dir, kind="train")
        return RunResult(Path(run_dir), counters["env_steps"], counters["updates"], counters["episodes"])
    return _run(cfg, run_dir, "train")


def collect(cfg: Config, run_dir: str | Path, steps: int | None = None) -> RunResult:
    """Phase 1: collect the initial dataset D_init with Plan2Explore (a p2e run marked as D_init)."""
    changes: dict[str, Any] = {"behavior.name": "p2e", "run.initial_dataset": True}
    if steps is not None:
        changes["run.steps"] = steps
    return _run(_with(cfg, **changes), run_dir, "collect")


def explore(cfg: Config, run_dir: str | Path, motif: str | Path, behavior: str = "sensei",
            steps: int | None = None) -> RunResult:
    """Phase 4: explore with a behaviour that needs R_psi (``sensei``, ``motif``, ``fixed``) from ``motif``."""
    if behavior not in SEMANTIC_BEHAVIORS:
        raise ConfigError(f"explore needs a behaviour that uses R_psi ({', '.join(SEMANTIC_BEHAVIORS)}), "
                          f"got {behavior!r}; use `sensei train --behavior {behavior}`")
    from sensei import paths

    motif = Path(motif)
    if not (motif / paths.MOTIF_METADATA_FILE).exists():
        raise SenseiError(f"{motif} is not a reward model folder (no {paths.MOTIF_METADATA_FILE}); "
                          "run `sensei distill` first")
    changes: dict[str, Any] = {"behavior.name": behavior, "motif.checkpoint": str(motif.resolve())}
    if steps is not None:
        changes["run.steps"] = steps
    return _run(_with(cfg, **changes), run_dir, "explore")


def finetune_config(source_cfg: Config, task: str, steps: int, scratch: bool, overrides: Changes = ()) -> Config:
    """The config of a downstream run: the explored run's env and model, a fresh DreamerV3 task behaviour;
    ``overrides`` (typed, or ``key=value`` texts) go on top."""
    changes: dict[str, Any] = {"behavior.name": "dreamer", "behavior.task_policy": False, "behavior.chi": 1.0,
                               "run.task": task, "run.steps": steps, "run.initial_dataset": False,
                               "motif.checkpoint": None}
    if not scratch:
        changes["run.prefill"] = 0  # the reused replay and world model replace random prefill
    return load_config([], {**changes, **dict(typed_changes(overrides))}, base=source_cfg)


def finetune(run_dir: str | Path, steps: int, task: str = "reward", scratch: bool = False,
             out: str | Path | None = None, overrides: Changes = ()) -> RunResult:
    """Phase 5: learn ``task`` with DreamerV3 from the world model and replay of the explored ``run_dir``
    (``scratch``: the same DreamerV3 from scratch, the baseline). Output in ``out``
    (default ``RUN_DIR/finetune-TASK[-scratch]``)."""
    from sensei import paths
    from sensei.config import read_config

    source = Path(run_dir)
    if not (source / paths.CONFIG_FILE).exists():
        raise SenseiError(f"{source} is not a run folder (no {paths.CONFIG_FILE}); "
                          "pass the folder of an explore/train run")
    cfg = finetune_config(read_config(source / paths.CONFIG_FILE), task, steps, scratch, overrides)
    out = Path(out) if out else source / paths.finetune_dir_name(task, scratch)
    if scratch:
        return _run(cfg, out, "finetune-scratch")
    return _run(cfg, out, "finetune", init_from=source.resolve(), replay_sources=(source.resolve(),))


def _annotate_settings(cfg: Config | AnnotateConfig | None, settings: dict[str, Any]) -> AnnotateConfig:
    base = cfg.annotate if isinstance(cfg, Config) else cfg
    wrapper = Config(annotate=base if base is not None else AnnotateConfig())  # load_config copies it
    return load_config([], {f"annotate.{k}": v for k, v in settings.items()}, base=wrapper).annotate


def annotate(run_dir: str | Path, cfg: Config | AnnotateConfig | None = None, env: str | None = None,
             **settings: Any) -> AnnotateResult:
    """Phase 2: sample pairs from ``run_dir``'s replay and label them (``settings``: AnnotateConfig fields,
    e.g. ``annotator="oracle", pairs=500``). Re-running resumes; asking for more pairs extends the job."""
    from sensei.annotate.session import run_annotation

    return run_annotation(Path(run_dir), _annotate_settings(cfg, settings), env_id=env)


def distill(run_dir: str | Path, cfg: Config | DistillConfig | None = None, labels: list[str | Path] | None = None,
            out: str | Path | None = None, grid: bool = False, workers: int = 1, progress: bool = True,
            **settings: Any):
    """Phase 3: train R_psi on the label store(s) of ``run_dir`` (or ``labels``) into ``out``
    (default ``RUN_DIR/motif``); ``settings`` are DistillConfig fields, e.g. ``epochs=10``.
    Returns the training result (best epoch, validation loss and accuracy)."""
    from sensei.motif.distill import distill as distill_rewards

    base = cfg.distill if isinstance(cfg, Config) else cfg
    wrapper = Config(distill=base if base is not None else DistillConfig())  # load_config copies it
    resolved = load_config([], {f"distill.{k}": v for k, v in settings.items()}, base=wrapper)
    return distill_rewards(run_dir, labels, out, resolved.distill, grid=grid, workers=workers, progress=progress)


@dataclass
class ReannotateResult:
    """Generation 2: the run folder (explored further) and the new R_psi."""

    run_dir: Path
    motif_dir: Path


def reannotate(run_dir: str | Path, steps: int, pairs: int = 1000, epochs: int = 10, progress: bool = True,
               **annotate_settings: Any) -> ReannotateResult:
    """Phase 6 (generation 2, paper: Pokemon Red): label pairs from a SENSEI run's own replay with the
    same annotator and prompt, retrain R_psi on old + new labels, relabel the replay, explore ``steps``
    more. ``annotate_settings``: extra AnnotateConfig fields (e.g. ``base_url=...``). Resumable."""
    from sensei.pipeline import reannotate as run_generation_2

    motif_dir = run_generation_2(Path(run_dir), steps, pairs, annotate_settings, epochs, progress)
    return ReannotateResult(Path(run_dir), motif_dir)


def pipeline(cfg: Config, root: str | Path):
    """Everything: collect -> annotate -> distill -> explore (SENSEI + ``pipeline.baselines``) ->
    finetune -> report, in one folder; complete stages are skipped. Returns a PipelineResult."""
    from sensei.pipeline import Pipeline

    return Pipeline(root, cfg).run()


def demo(root: str | Path = "runs/demo", progress: bool = True, overrides: Changes | None = None):
    """The `demo` preset's pipeline (SENSEI vs Plan2Explore on MiniGrid DoorKey-5x5, oracle annotator);
    ``overrides``: changes on top of the preset (typed, or the CLI's ``--set`` texts)."""
    cfg = load_config(["demo"], {"run.progress": progress, "annotate.progress": progress,
                                 **dict(typed_changes(overrides))})
    start = time.time()
    result = pipeline(cfg, root)
    result.seconds = time.time() - start
    return result


__all__ = ["RunResult", "AnnotateResult", "ReannotateResult", "train", "collect", "explore", "finetune",
           "finetune_config", "annotate", "distill", "reannotate", "pipeline", "demo"]
