"""The trials of an experiment and the ``sensei`` commands each one runs, as data.

This is the one place that knows how a phase is started (today: a ``sensei`` subcommand per
phase, the same commands as ``sensei pipeline``); the runner only executes the steps.

Layout under the experiment folder ``OUT``::

    OUT/<env>/shared-s<seed>/collect/          D_init (Plan2Explore) + annotations/ (label store)
    OUT/<env>/shared-s<seed>/motif/            R_psi, shared by every method and variant
    OUT/<env>/<variant>/explore/<method>-s<seed>/    one exploration run per trial
    OUT/<env>/<variant>/finetune/<method>-s<seed>/   downstream task from that run's world model
    OUT/<env>/<variant>/finetune/scratch-s<seed>/    DreamerV3 from scratch on the same task
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from sensei.experiment.spec import MODEL_FREE_METHODS, SEMANTIC_METHODS, ExperimentSpec


@dataclass(frozen=True)
class Step:
    """One ``sensei`` command of a trial, writing into ``folder`` (``steps``: its env-step target)."""

    name: str
    argv: tuple[str, ...]
    folder: Path
    steps: Optional[int] = None


@dataclass(frozen=True)
class Task:
    """One Ray Tune trial: its steps run in order; it starts once every task in ``deps`` is done."""

    id: str
    kind: str  # shared | explore | finetune
    env: str
    variant: str
    method: str
    seed: int
    steps: tuple[Step, ...]
    deps: tuple[str, ...] = ()

    @property
    def run_dir(self) -> Path:
        """The folder of the task's last step (the run the report reads)."""
        return self.steps[-1].folder


def env_slug(env_id: str) -> str:
    """``minigrid:DoorKey-5x5`` -> ``minigrid_DoorKey-5x5`` (a folder name)."""
    return env_id.replace(":", "_").replace("/", "_")


def _train_flags(spec: ExperimentSpec, env: str, seed: int, extra: list[str]) -> list[str]:
    flags = [f"--preset={p}" for p in spec.presets] + ["--env", env, "--seed", str(seed)]
    for text in [*spec.overrides, *extra, "run.progress=false", f"agent.threads={spec.cpus_per_trial}"]:
        flags += ["--set", text]
    return flags


def _shared_task(spec: ExperimentSpec, out: Path, env: str, seed: int) -> Task:
    root = out / env_slug(env) / f"shared-s{seed}"
    collect, motif = root / "collect", root / "motif"
    steps = (
        Step("collect", ("collect", "--run-dir", str(collect), "--steps", str(spec.collect_steps),
                         *_train_flags(spec, env, seed, [])), collect, spec.collect_steps),
        Step("annotate", ("annotate", str(collect), "--annotator", spec.annotator, "--pairs", str(spec.pairs),
                          "--seed", str(seed), *spec.annotate_args, "--no-progress"), collect),
        Step("distill", ("distill", str(collect), "--out", str(motif), "--epochs", str(spec.distill_epochs),
                         *spec.distill_args, "--no-progress"), motif),
    )
    return Task(f"{env}/shared-s{seed}", "shared", env, "-", "shared", seed, steps)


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
                    run_dir = base / "explore" / f"{method}-s{seed}"
                    extra = [*spec.method_overrides.get(method, []), *variant_overrides]
                    if method in SEMANTIC_METHODS:
                        motif = shared[seed].run_dir
                        argv = ("explore", "--behavior", method, "--motif", str(motif))
                        deps: tuple[str, ...] = (shared[seed].id,)
                    else:
                        argv, deps = ("train", "--behavior", method), ()
                    argv += ("--run-dir", str(run_dir), "--steps", str(spec.steps),
                             *_train_flags(spec, env, seed, extra))
                    task = Task(f"{env}/{variant}/explore/{method}-s{seed}", "explore", env, variant, method, seed,
                                (Step("explore", argv, run_dir, spec.steps),), deps)
                    explore[method, seed] = task
                    tasks.append(task)
            if spec.finetune_steps > 0:
                tasks += _finetune_tasks(spec, base, env, variant, explore)
    return tasks


def _finetune_tasks(spec: ExperimentSpec, base: Path, env: str, variant: str,
                    explore: dict[tuple[str, int], Task]) -> list[Task]:
    """Finetuning from every explored world model, and from scratch (configured like the first one)."""
    with_model = [m for m in spec.methods if m not in MODEL_FREE_METHODS]
    tasks = []
    common = ("--task", spec.task, "--steps", str(spec.finetune_steps), "--set", "run.progress=false",
              "--set", f"agent.threads={spec.cpus_per_trial}")
    for seed in spec.seeds:
        for method in with_model + (["scratch"] if with_model else []):
            source = explore[(method if method != "scratch" else with_model[0]), seed]
            out_dir = base / "finetune" / f"{method}-s{seed}"
            argv = ("finetune", str(source.run_dir), *common, "--out", str(out_dir),
                    *(("--scratch",) if method == "scratch" else ()))
            tasks.append(Task(f"{env}/{variant}/finetune/{method}-s{seed}", "finetune", env, variant, method, seed,
                              (Step("finetune", argv, out_dir, spec.finetune_steps),), (source.id,)))
    return tasks


def waves(tasks: list[Task]) -> list[list[Task]]:
    """Tasks grouped so that each group depends only on earlier groups (one Tune run per group)."""
    depth: dict[str, int] = {}
    for task in tasks:  # build_tasks lists every task after its dependencies
        depth[task.id] = 1 + max((depth[d] for d in task.deps), default=-1)
    return [[t for t in tasks if depth[t.id] == k] for k in range(max(depth.values(), default=-1) + 1)]
