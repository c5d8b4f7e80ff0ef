"""The trials of an experiment and the phase calls each one runs, as data.

This is the one place that knows how a phase is started: a :class:`Step` names a function of
:mod:`sensei.phases` and its JSON-serialisable keyword arguments (a training step carries its
fully resolved config as :func:`sensei.config.to_dict`); :mod:`sensei.experiment.worker` makes
the call and the runner only executes the steps.

Layout under the experiment folder ``OUT``::

    OUT/<env>/shared-s<seed>/collect/          D_init (Plan2Explore) + annotations/ (label store)
    OUT/<env>/shared-s<seed>/motif/            R_psi, shared by every method and variant
    OUT/<env>/<variant>/explore/<method>-s<seed>/    one exploration run per trial
    OUT/<env>/<variant>/finetune/<method>-s<seed>/   downstream task from that run's world model
    OUT/<env>/<variant>/finetune/scratch-s<seed>/    DreamerV3 from scratch on the same task
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Optional

from sensei import paths
from sensei.config import Config, load_config, to_dict
from sensei.errors import ConfigError
from sensei.experiment.spec import MODEL_FREE_METHODS, SEMANTIC_METHODS, ExperimentSpec, method_behavior, stage_settings

#: Phases whose ``cfg`` keyword is a whole config (sent as :func:`sensei.config.to_dict`).
CONFIG_PHASES = ("collect", "train", "explore")


@dataclass(frozen=True)
class Step:
    """One phase call of a trial, writing into ``folder`` (``steps``: its env-step target).

    ``name`` names the step's marker and log; ``phase`` is the :mod:`sensei.phases` function called
    with ``kwargs``. ``error`` is set instead when the step's config did not resolve: running the
    step then fails with it, so one bad trial is reported without stopping the others. ``after``
    fingerprints what the step consumes (the calls of the steps before it in its task and of the
    tasks it depends on, transitively): when one of those changes, this one is no longer done.
    """

    name: str
    phase: str
    kwargs: dict[str, Any] = field(hash=False)
    folder: Path
    steps: Optional[int] = None
    error: Optional[str] = None
    after: Optional[str] = None

    def data(self) -> dict[str, Any]:
        """What the worker runs (and what a finished step's marker records)."""
        return {"phase": self.phase, "kwargs": self.kwargs}


@dataclass(frozen=True)
class Task:
    """One trial: its steps run in order; it starts once every task in ``deps`` is done."""

    id: str
    kind: str  # shared | explore | finetune
    env: str
    variant: str
    method: str
    seed: int
    steps: tuple[Step, ...]
    deps: tuple[str, ...] = ()
    external: bool = False  # another experiment's shared stages (spec.shared_from): read, never run, from here

    @property
    def run_dir(self) -> Path:
        """The folder of the task's last step (the run the report reads)."""
        return self.steps[-1].folder


def _fingerprint(upstream: list[str], steps: tuple[Step, ...]) -> str:
    text = json.dumps([upstream, [[s.data(), s.after] for s in steps]], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def chain(tasks: list[Task]) -> list[Task]:
    """``tasks`` (each after its dependencies) with every step's ``after`` set (see :class:`Step`)."""
    done: dict[str, Task] = {}
    for task in tasks:
        upstream = [_fingerprint([], done[d].steps) for d in task.deps]
        steps: list[Step] = []
        for step in task.steps:
            steps.append(replace(step, after=_fingerprint(upstream, tuple(steps))))
        done[task.id] = replace(task, steps=tuple(steps))
    return list(done.values())


def env_slug(env_id: str) -> str:
    """``minigrid:DoorKey-5x5`` -> ``minigrid_DoorKey-5x5`` (a folder name)."""
    return env_id.replace(":", "_").replace("/", "_")


def marker_path(folder: Path, name: str) -> Path:
    """The marker a finished step ``name`` leaves in its folder (the call it finished, and its upstream)."""
    return Path(folder) / f"experiment-{name}.json"


def plain(data: Any) -> Any:
    """``data`` as it reads back from JSON (tuples as lists), so a marker compares equal to its step."""
    return json.loads(json.dumps(data))


_MISSING = object()
# Keys that set only how fast a step runs, not what it computes: a finished step stays done when they differ
# (a spec's cpus_per_trial, which sets agent.threads, may change between invocations or spec files).
SPEED_ONLY = {"agent": ("threads",)}


def as_recorded(cfg: dict[str, Any], recorded: dict[str, Any]) -> dict[str, Any] | None:
    """``recorded`` (a finished step's config) when ``cfg`` is that config with only the keys added to the
    schema since, each at its default (a new key's default keeps the old behaviour), and the SPEED_ONLY keys
    at any value; else None (a value changed, or a key was removed)."""
    cfg, defaults = plain(cfg), plain(to_dict(Config()))
    for section, keys in SPEED_ONLY.items():  # compared as if recorded's
        if isinstance(cfg.get(section), dict) and isinstance(recorded.get(section), dict):
            cfg[section] = {**cfg[section], **{k: recorded[section][k] for k in keys if k in recorded[section]}}
    if set(recorded) - set(cfg):
        return None
    for section, values in cfg.items():
        old, default = recorded.get(section), defaults.get(section)
        if old is None:
            if values != default:
                return None
            continue
        if not isinstance(values, dict) or not isinstance(old, dict):
            if values != old:
                return None
            continue
        if set(old) - set(values):
            return None
        for key, value in values.items():
            if (old[key] if key in old else (default or {}).get(key, _MISSING)) != value:
                return None
    return recorded


def _recorded_config(folder: Path, name: str, cfg: dict[str, Any]) -> dict[str, Any]:
    """The config a finished step recorded, when ``cfg`` is the same config grown by keys added since at their
    defaults (so that a newer sensei resumes an experiment instead of redoing it) or run at another thread count;
    else ``cfg``."""
    marker = marker_path(folder, name)
    if not marker.exists():
        return cfg
    try:
        recorded = json.loads(marker.read_text())["step"]["kwargs"]["cfg"]
    except (OSError, ValueError, KeyError, TypeError):
        return cfg
    same = as_recorded(cfg, recorded) if isinstance(recorded, dict) else None
    return cfg if same is None else same


def _train_step(name: str, phase: str, spec: ExperimentSpec, env: str, seed: int, extra: list[str],
                folder: Path, steps: int, **kwargs: Any) -> Step:
    """A training-type step whose config is resolved now from the spec (the CLI's order: flags, then ``--set``);
    a finished step's recorded config stands in for it where the two differ only by keys added since (or by
    SPEED_ONLY keys)."""
    overrides = [f"env.id={env}", f"run.seed={seed}", f"env.seed={seed}", *spec.overrides, *extra,
                 "run.progress=false", f"agent.threads={spec.cpus_per_trial}"]
    kwargs = {"run_dir": str(folder), "steps": steps, **kwargs}
    try:
        cfg = to_dict(load_config(spec.presets, overrides))
    except ConfigError as err:
        return Step(name, phase, kwargs, folder, steps, error=str(err))
    return Step(name, phase, {"cfg": _recorded_config(folder, name, cfg), **kwargs}, folder, steps)


def _section(section: str, settings: dict[str, Any]) -> dict[str, Any]:
    """``{key: value}`` -> ``{"section.key": value}``, a phase's ``overrides``."""
    return {f"{section}.{key}": value for key, value in settings.items()}


def _shared_task(spec: ExperimentSpec, out: Path, env: str, seed: int) -> Task:
    root = Path(spec.shared_from or out) / env_slug(env) / paths.method_dir_name("shared", seed)
    collect, motif = root / paths.COLLECT_DIR, root / paths.MOTIF_DIR
    # The phases take their section's other keys as typed ``overrides`` (the spec's settings, the seed).
    annotate = {"run_dir": str(collect), "annotator": spec.annotator, "pairs": spec.pairs, "progress": False,
                "overrides": _section("annotate", {**stage_settings(spec, "annotate"), "seed": seed})}
    distill = {"run_dir": str(collect), "out": str(motif), "epochs": spec.distill_epochs, "progress": False,
               "overrides": _section("distill", {**stage_settings(spec, "distill"), "seed": seed})}  # R_psi per seed
    steps = (
        _train_step("collect", "collect", spec, env, seed, [], collect, spec.collect_steps),
        Step("annotate", "annotate", annotate, collect),
        Step("distill", "distill", distill, motif),
    )
    return Task(f"{env}/shared-s{seed}", "shared", env, "-", "shared", seed, steps,
                external=spec.shared_from is not None)


def build_tasks(spec: ExperimentSpec, out: Path) -> list[Task]:
    """Every trial of ``spec`` under ``out``, each after the tasks it depends on."""
    out = Path(out).resolve()
    tasks: list[Task] = []
    for env in spec.envs:
        shared = {seed: _shared_task(spec, out, env, seed) for seed in spec.seeds} if spec.needs_shared() else {}
        tasks += shared.values()
        for variant, variant_overrides in spec.variants.items():
            base = out / env_slug(env) / variant
            explore: dict[tuple[str, int], Task] = {}
            for seed in spec.seeds:
                for method in spec.methods:
                    run_dir = base / paths.EXPLORE_DIR / paths.method_dir_name(method, seed)
                    extra = [*spec.method_overrides.get(method, []), *variant_overrides]
                    if method_behavior(method) in SEMANTIC_METHODS:
                        step = _train_step("explore", "explore", spec, env, seed, extra, run_dir, spec.steps,
                                           behavior=method_behavior(method), motif=str(shared[seed].run_dir))
                        deps: tuple[str, ...] = (shared[seed].id,)
                    else:
                        step = _train_step("explore", "train", spec, env, seed, extra, run_dir, spec.steps,
                                           behavior=method_behavior(method))
                        deps = ()
                    task = Task(f"{env}/{variant}/explore/{method}-s{seed}", "explore", env, variant, method, seed,
                                (step,), deps)
                    explore[method, seed] = task
                    tasks.append(task)
            if spec.finetune_steps > 0:
                tasks += _finetune_tasks(spec, base, env, variant, explore)
    return chain(tasks)


def _finetune_tasks(spec: ExperimentSpec, base: Path, env: str, variant: str,
                    explore: dict[tuple[str, int], Task]) -> list[Task]:
    """Finetuning from every explored world model, and from scratch (configured like the first one)."""
    with_model = [m for m in spec.methods if method_behavior(m) not in MODEL_FREE_METHODS]
    tasks = []
    overrides = ["run.progress=false", f"agent.threads={spec.cpus_per_trial}"]
    for seed in spec.seeds:
        for method in with_model + (["scratch"] if with_model else []):
            source = explore[(method if method != "scratch" else with_model[0]), seed]
            out_dir = base / paths.FINETUNE_DIR / paths.method_dir_name(method, seed)
            kwargs = {"run_dir": str(source.run_dir), "steps": spec.finetune_steps, "task": spec.task,
                      "scratch": method == "scratch", "out": str(out_dir), "overrides": overrides}
            tasks.append(Task(f"{env}/{variant}/finetune/{method}-s{seed}", "finetune", env, variant, method, seed,
                              (Step("finetune", "finetune", kwargs, out_dir, spec.finetune_steps),), (source.id,)))
    return tasks


def waves(tasks: list[Task]) -> list[list[Task]]:
    """Tasks grouped so that each group depends only on earlier groups (one Tune run per group)."""
    depth: dict[str, int] = {}
    for task in tasks:  # build_tasks lists every task after its dependencies
        depth[task.id] = 1 + max((depth[d] for d in task.deps), default=-1)
    return [[t for t in tasks if depth[t.id] == k] for k in range(max(depth.values(), default=-1) + 1)]
