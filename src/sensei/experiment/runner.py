"""Runs an experiment's trials, resumably, on this machine or on Ray Tune, and writes the summary.

Each trial runs its steps (phase calls, see :mod:`sensei.experiment.tasks`) in a
:mod:`sensei.experiment.worker` subprocess with ``cpus_per_trial`` torch/OpenMP threads. On one
machine (the default) a pool of ``cores // cpus_per_trial`` threads starts them, so no more trials
run than the cores hold; on Ray (``ray=True``, or an ``address`` of a cluster: work that leaves the
machine) each trial is a Tune trial holding as many Ray CPUs. A step's call is
``experiment-<step>.step.json`` and its output ``experiment-<step>.log`` in the step's folder.
A finished step leaves ``experiment-<step>.json`` there; re-running the experiment skips those
and resumes the others from their run folders' checkpoints. A step whose call changed (a spec
edit) runs again; a finished step that consumed its old output (a later step of its task, or a
trial depending on it: the marker records an upstream fingerprint) is no longer done, and since
its phase would only resume the old folder, it stops with an error naming the folder to move
aside (or the marker to delete, keeping the old result). A failed trial is retried ``retries``
times; a trial that still fails is reported in ``summary.json`` with its error (its dependents as
``blocked``), never dropped.
Trials run in waves (shared stages and independent runs, then the runs needing R_psi, then
finetuning), one pool (or Tune run) per wave, so a trial never holds a CPU while waiting for another.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from sensei import guard, paths
from sensei.errors import SenseiError
from sensei.experiment.report import trial_warnings
from sensei.experiment.spec import ExperimentSpec
from sensei.experiment.tasks import Step, Task, build_tasks, marker_path, plain, waves
from sensei.utils import atomic_write_text, read_jsonl

SUMMARY = "summary.json"
_POLL_S = 2.0


def _marker(step: Step) -> Path:
    return marker_path(step.folder, step.name)


def _marker_state(step: Step) -> str:
    """``missing``, ``changed`` (another call), ``stale`` (this call, on upstream output that has
    changed since) or ``done``. A marker from before upstream fingerprints existed counts as matching."""
    path = _marker(step)
    if not path.exists():
        return "missing"
    marker = json.loads(path.read_text())
    if marker.get("step") != plain(step.data()):
        return "changed"
    return "done" if marker.get("after", step.after) == step.after else "stale"


def step_done(step: Step) -> bool:
    """Whether ``step`` finished with exactly this call, on exactly the upstream calls it consumed
    (a changed call runs again and resumes)."""
    return _marker_state(step) == "done"


def task_done(task: Task) -> bool:
    """Whether every step of ``task`` finished with exactly its current call."""
    return all(step_done(s) for s in task.steps)


def last_env_steps(folder: Path) -> int | None:
    """The env-step count of a run folder's newest metrics record (None before the first one)."""
    steps = [r["env_steps"] for r in read_jsonl(folder / paths.METRICS_FILE) if "env_steps" in r]
    return int(steps[-1]) if steps else None


_LIVE: set[subprocess.Popen] = set()  # the running workers of this process's local trials
_LIVE_LOCK = threading.Lock()


def _interrupt_workers() -> None:
    """Pass an interrupt on, once, to every running worker: each checkpoints and exits. Workers run in sessions
    of their own, so a Ctrl-C in the terminal and a ``kill -INT`` of the experiment alike reach them only here."""
    with _LIVE_LOCK:
        for proc in _LIVE:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)


def _die_with_parent() -> None:
    """In the child: get SIGKILL when the trial process dies (a killed experiment leaves no orphans)."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _check_labels(step: Step) -> None:
    from sensei.labeling.store import unlabelled_pairs

    for path, pending in unlabelled_pairs(step.folder).items():
        raise SenseiError(f"{pending} pairs of {path} are still unlabelled (requests failed); "
                          "re-run the experiment to retry them")


def _describe(step: Step) -> str:
    """The log's header line: the phase call, its config shown only as ``cfg=...``."""
    shown = ", ".join(f"{k}={'...' if k == 'cfg' else repr(v)}" for k, v in step.kwargs.items())
    return f"sensei.phases.{step.phase}({shown})"


def run_step(step: Step, threads: int, report=None) -> None:
    """Run one step's phase call in a worker subprocess (log: ``FOLDER/experiment-<step>.log``)."""
    if step.error is not None:
        raise SenseiError(f"{step.name}: {step.error}")
    if _marker_state(step) == "stale":  # its phase would resume the old folder and keep results built on the old input
        raise SenseiError(f"{step.name} in {step.folder} finished on the output of an earlier stage that has "
                          f"changed since; move {step.folder} aside to redo it on the new output, or delete "
                          f"{_marker(step)} to keep the old result")
    step.folder.mkdir(parents=True, exist_ok=True)
    log_path = step.folder / f"experiment-{step.name}.log"
    step_path = step.folder / f"experiment-{step.name}.step.json"
    atomic_write_text(step_path, json.dumps(step.data(), indent=1))
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"}
    with open(log_path, "a") as log:
        log.write(f"\n$ {_describe(step)}\n")
        log.flush()
        proc = subprocess.Popen([sys.executable, "-m", "sensei.experiment.worker", str(step_path)], stdout=log,
                                stderr=subprocess.STDOUT, env=env, preexec_fn=_die_with_parent,
                                start_new_session=True)
        with _LIVE_LOCK:
            _LIVE.add(proc)
        try:
            while proc.poll() is None:
                time.sleep(_POLL_S)
                if report is not None and step.steps is not None:
                    report({"step": step.name, "env_steps": last_env_steps(step.folder) or 0})
        finally:
            with _LIVE_LOCK:
                _LIVE.discard(proc)
    if proc.returncode != 0:
        tail = [line for line in log_path.read_text().splitlines() if line.strip()][-1:]
        raise SenseiError(f"{step.name} failed (exit {proc.returncode}): {tail[0] if tail else ''} "
                          f"[log: {log_path}]")
    if step.name == "annotate":
        _check_labels(step)
    atomic_write_text(_marker(step), json.dumps({"step": step.data(), "after": step.after}))


def _attempts_path(status_dir: Path, task: Task) -> Path:
    return status_dir / (task.id.replace("/", "__").replace(":", "_") + ".json")


def _trial(config: dict, tasks: dict[str, Task], status_dir: str, threads: int) -> None:
    """The Ray Tune trainable: run the task's unfinished steps, reporting env steps as they grow."""
    from ray import tune

    task = tasks[config["task"]]
    _count_attempt(Path(status_dir), task)
    for step in task.steps:
        if not step_done(step):
            run_step(step, threads, report=tune.report)
    tune.report({"step": "done", "env_steps": last_env_steps(task.run_dir) or 0})


def _count_attempt(status_dir: Path, task: Task) -> None:
    path = _attempts_path(status_dir, task)
    attempts = json.loads(path.read_text())["attempts"] + 1 if path.exists() else 1
    atomic_write_text(path, json.dumps({"attempts": attempts}))


def _local_trial(task: Task, status_dir: Path, threads: int, retries: int, stop: threading.Event) -> str | None:
    """Run ``task``'s unfinished steps, trying again ``retries`` times; its last error (None: it finished or
    ``stop`` was set: an interrupt, whose cut-off steps are no failure)."""
    error: str | None = None
    for _ in range(1 + retries):
        if stop.is_set():
            return None
        _count_attempt(status_dir, task)
        try:
            for step in task.steps:
                if not step_done(step) and not stop.is_set():
                    run_step(step, threads)
            return None
        except Exception as err:  # noqa: BLE001 - any failure of one trial is reported, not raised
            error = str(err) or type(err).__name__
    return error


def _fit_local(wave: list[Task], spec: ExperimentSpec, status_dir: Path, num_cpus: int | None) -> dict[str, str | None]:
    """One wave on this machine: ``cores // cpus_per_trial`` trials at a time; each task's error (None: finished).
    An interrupt (Ctrl-C) ends the wait at once: the trials it cut off are left out (pending)."""
    from concurrent.futures import ThreadPoolExecutor, as_completed

    cores = num_cpus or os.cpu_count() or 1
    stop = threading.Event()
    pool = ThreadPoolExecutor(max_workers=max(1, min(len(wave), cores // spec.cpus_per_trial)))
    futures = {pool.submit(_local_trial, task, status_dir, spec.cpus_per_trial, spec.retries, stop): task
               for task in wave}
    errors: dict[str, str | None] = {}
    try:
        for future in as_completed(futures):
            task_id = futures[future].id
            errors[task_id] = future.result()
            print(f"[experiment] {task_id}: {'failed: ' + str(errors[task_id]) if errors[task_id] else 'finished'}",
                  flush=True)
    except KeyboardInterrupt:  # the workers checkpoint and exit; their threads end with them
        stop.set()
        _interrupt_workers()
        pool.shutdown(wait=False, cancel_futures=True)
    else:
        pool.shutdown()
    return errors


def _fit(wave: list[Task], k: int, spec: ExperimentSpec, out: Path, status_dir: Path) -> dict[str, str | None]:
    """One Tune run over ``wave``; returns each task's error (None when it finished)."""
    from ray import tune

    trainable = tune.with_resources(
        tune.with_parameters(_trial, tasks={t.id: t for t in wave}, status_dir=str(status_dir),
                             threads=spec.cpus_per_trial),
        {"cpu": spec.cpus_per_trial})
    tuner = tune.Tuner(
        trainable, param_space={"task": tune.grid_search([t.id for t in wave])},
        run_config=tune.RunConfig(
            name=f"wave{k}-{time.strftime('%Y%m%d-%H%M%S')}", storage_path=str(out / "ray"), verbose=1,
            failure_config=tune.FailureConfig(max_failures=spec.retries)))
    return trial_errors(tuner.fit())


def trial_errors(results: Any) -> dict[str, str | None]:
    """Each trial's error (None: it ended without one) from a Tune result grid. A trial an interrupt kept from
    starting has no config and is left out; one it stopped mid-run ends without an error but unfinished, which
    the caller tells from its markers (:func:`task_done`)."""
    errors: dict[str, str | None] = {}
    for result in results:
        if getattr(result, "config", None) is None:
            continue
        errors[result.config["task"]] = _error_text(result.error) if result.error else None
    return errors


def _error_text(error: BaseException) -> str:
    """The sensei error message inside a Ray/Tune exception (its last line naming the failure)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    ours = [line for line in lines if "SenseiError" in line or "failed (exit" in line]
    return (ours[-1] if ours else lines[-1] if lines else type(error).__name__).removeprefix(
        "sensei.errors.SenseiError: ")


def run_experiment(spec: ExperimentSpec, out: Path, address: str | None = None,
                   num_cpus: int | None = None, ray: bool = False) -> dict[str, Any]:
    """Run every unfinished trial of ``spec`` into ``out``; returns the summary. On this machine (``num_cpus``
    cores, default all) unless ``ray`` (a local Ray Tune) or ``address`` (a Ray cluster). The experiment folder
    is locked for the run: a second ``sensei experiment`` on it is refused."""
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    with guard.hold(out, "experiment folder"):  # each trial's worker locks the run folder it drives
        return _run_experiment(spec, out, address, num_cpus, ray or address is not None)


def _start_ray(address: str | None, num_cpus: int | None) -> None:
    try:
        import ray
    except ImportError as err:
        raise SenseiError("sensei experiment on Ray needs Ray Tune: pip install 'sensei[experiment]' "
                          "(or leave out --ray / --address to run the trials on this machine)") from err
    try:
        ray.init(address=address, num_cpus=None if address else num_cpus, include_dashboard=False,
                 log_to_driver=False, ignore_reinit_error=True)
    except Exception as err:  # noqa: BLE001 - Ray raises several types for a bad address
        raise SenseiError(f"could not start or reach Ray ({err}); check --address "
                          "(e.g. ray://HOST:10001 or HOST:6379) or leave it out to run on this machine") from err


def _external_error(task: Task, spec: ExperimentSpec) -> str:
    """Why a shared task of ``spec.shared_from`` is not usable from here (it is unfinished there, or its settings
    differ from this spec's), and what to do."""
    state = next((s for s in map(_marker_state, task.steps) if s != "done"), "missing")
    why = {"missing": "are not finished", "changed": "were made with other settings than this spec's",
           "stale": "were redone after their last step finished"}[state]
    return (f"the shared stages in {task.run_dir.parent} (shared_from) {why}; finish them with the experiment that "
            f"owns {spec.shared_from} (same envs, seeds, presets, overrides, collect, annotate and distill keys), "
            "or leave out shared_from to make this experiment's own")


def _run_experiment(spec: ExperimentSpec, out: Path, address: str | None, num_cpus: int | None,
                    on_ray: bool) -> dict[str, Any]:
    status_dir = out / "status"
    tasks = build_tasks(spec, out)
    outcome: dict[str, tuple[str, str | None]] = {}
    unfinished: list[str] = []
    if on_ray:
        _start_ray(address, num_cpus)
    try:
        for task in tasks:  # attempts count this invocation's tries
            _attempts_path(status_dir, task).unlink(missing_ok=True)
        for k, wave in enumerate(waves(tasks)):
            todo = []
            for task in wave:
                if task_done(task):
                    outcome[task.id] = ("done", None)
                    continue
                if task.external:  # spec.shared_from's stages: this runner reads them and never runs them
                    outcome[task.id] = ("blocked", _external_error(task, spec))
                    continue
                failed = [d for d in task.deps if outcome[d][0] != "done"]
                if failed:
                    outcome[task.id] = ("blocked", f"needs {failed[0]} ({outcome[failed[0]][0]})")
                    continue
                todo.append(task)
            print(f"[experiment] wave {k + 1}: {len(todo)} trial(s) to run, "
                  f"{len(wave) - len(todo)} finished or blocked", flush=True)
            if todo:
                errors = (_fit(todo, k, spec, out, status_dir) if on_ray
                          else _fit_local(todo, spec, status_dir, num_cpus))
                for task in todo:  # done only where its markers say so: an interrupted trial ends without error
                    error = errors.get(task.id)
                    outcome[task.id] = (("failed", error) if error else ("done", None) if task_done(task)
                                        else ("pending", None))
                unfinished = [t.id for t in todo if outcome[t.id][0] == "pending"]
                if unfinished:
                    break
    finally:
        if on_ray and address is None:
            import ray

            ray.shutdown()
    summary = _summary(tasks, outcome, status_dir)
    atomic_write_text(out / SUMMARY, json.dumps(summary, indent=1))
    if unfinished:  # a Ctrl-C (or SIGTERM, which Tune catches) ended the wave early: the rest resumes next call
        raise KeyboardInterrupt(f"{len(unfinished)} trial(s) unfinished, e.g. {unfinished[0]}")
    return summary


def _summary(tasks: list[Task], outcome: dict[str, tuple[str, str | None]], status_dir: Path) -> dict[str, Any]:
    rows = []
    for task in tasks:
        status, error = outcome.get(task.id, ("pending", None))  # a wave an interrupt kept from starting
        attempts = _attempts_path(status_dir, task)
        rows.append({"id": task.id, "kind": task.kind, "env": task.env, "variant": task.variant,
                     "method": task.method, "seed": task.seed, "status": status,
                     "env_steps": last_env_steps(task.run_dir) if task.kind != "shared" else None,
                     "attempts": json.loads(attempts.read_text())["attempts"] if attempts.exists() else 0,
                     "error": error, "run_dir": str(task.run_dir),
                     "warnings": trial_warnings(dict.fromkeys(step.folder for step in task.steps))})
    counts = {s: sum(r["status"] == s for r in rows) for s in ("done", "failed", "blocked", "pending")}
    return {"counts": counts, "tasks": rows}


def current_summary(spec: ExperimentSpec, out: Path) -> dict[str, Any]:
    """The summary as the folders stand now, for ``--report`` during a run or after a stop.

    A trial whose steps all finished is ``done``; one the last completed invocation reported as
    ``failed`` or ``blocked`` keeps that status and error; every other trial is ``pending``.
    """
    out = Path(out).resolve()
    tasks = build_tasks(spec, out)
    previous = {row["id"]: row for row in (read_summary(out) or {"tasks": []})["tasks"]}
    outcome: dict[str, tuple[str, str | None]] = {}
    for task in tasks:
        before = previous.get(task.id, {})
        if task_done(task):
            outcome[task.id] = ("done", None)
        elif before.get("status") in ("failed", "blocked"):
            outcome[task.id] = (before["status"], before.get("error"))
        else:
            outcome[task.id] = ("pending", None)
    return _summary(tasks, outcome, out / "status")


def read_summary(out: Path) -> dict[str, Any] | None:
    """The summary written by the last :func:`run_experiment` into ``out`` (None before the first)."""
    path = Path(out) / SUMMARY
    return json.loads(path.read_text()) if path.exists() else None


def print_summary(summary: dict[str, Any]) -> None:
    """The trial table: id, status, env steps, attempts in the last invocation, error."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title="sensei experiment: trials")
    for col in ("trial", "status", "env steps", "attempts", "error"):
        table.add_column(col, overflow="fold")
    for row in summary["tasks"]:
        table.add_row(row["id"], row["status"], "" if row["env_steps"] is None else str(row["env_steps"]),
                      str(row["attempts"]), row["error"] or "")
    Console(width=max(120, Console().width)).print(table)
    for row in summary["tasks"]:  # what the trials warned about (e.g. SENSEI's switch stuck in one mode)
        for text in row.get("warnings") or []:
            print(f"warning: {row['id']}: {text}", flush=True)
    print(", ".join(f"{n} {s}" for s, n in summary["counts"].items()), flush=True)
