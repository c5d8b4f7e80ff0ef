"""An experiment's trial summaries on disk: writing them as each trial finishes, and reading them back as runs.

``sensei experiment SPEC --summaries DIR`` calls :func:`write_summaries`; ``sensei experiment SPEC --report
--from-summaries DIR`` builds the report from :func:`summaries_as_runs`, without the experiment's own folder
(what :mod:`sensei.experiment.summary` puts in each folder is described there).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sensei import paths
from sensei.experiment.runner import task_done
from sensei.experiment.summary import COPIED, FORMAT, SUMMARY_FILE, run_summary
from sensei.experiment.tasks import build_tasks, env_slug
from sensei.utils import atomic_write_text


def write_summaries(spec, out: str | os.PathLike, dest: str | os.PathLike) -> tuple[list[Path], list[Path]]:
    """A summary folder (module docstring) of every finished exploration and finetuning trial of ``spec``
    (experiment folder ``out``) in ``dest``, at the trial's place (``<env>/<variant>/<kind>/<method>-s<seed>/``);
    exploration runs are scored with their seed's R_psi when the experiment distilled one. A summary newer
    than its run's checkpoint and of the current format is kept (one from an older sensei is written anew, with
what the newer format adds). Returns (written, kept) summary.json paths."""
    tasks = build_tasks(spec, Path(out))
    motif = {(t.env, t.seed): t.run_dir for t in tasks if t.kind == "shared" and task_done(t)}
    written, kept = [], []
    for task in tasks:
        if task.kind == "shared" or not task_done(task):
            continue
        folder = summary_folder(dest, task)
        path = folder / SUMMARY_FILE
        checkpoint = task.run_dir / paths.CHECKPOINT_FILE
        if (path.exists() and checkpoint.exists() and path.stat().st_mtime_ns >= checkpoint.stat().st_mtime_ns
                and _format(path) == FORMAT):
            kept.append(path)
            continue
        scorer = motif.get((task.env, task.seed)) if task.kind == "explore" else None
        summary = run_summary(task.run_dir, scorer)
        summary.update({"trial": task.id, "method": task.method, "kind": task.kind})
        folder.mkdir(parents=True, exist_ok=True)
        for name in COPIED:
            if (task.run_dir / name).exists():
                atomic_write_text(folder / name, (task.run_dir / name).read_text())
        atomic_write_text(path, json.dumps(summary, indent=1, default=float) + "\n")
        written.append(path)
    return written, kept


def _format(path: Path) -> str | None:
    """The ``format`` a summary.json says it has (None if unreadable)."""
    try:
        return json.loads(path.read_text()).get("format")
    except (OSError, ValueError):
        return None


def summary_folder(dest: str | os.PathLike, task) -> Path:
    """Where :func:`write_summaries` puts ``task``'s summary folder under ``dest``."""
    return Path(dest) / env_slug(task.env) / task.variant / task.kind / task.id.rsplit("/", 1)[1]


def summaries_as_runs(spec, dest: str | os.PathLike) -> dict[str, Any]:
    """An experiment summary (the runner's layout) whose trials are the summary folders in ``dest``: a trial
    is ``done`` when its folder holds a summary.json, else ``pending``; the report reads these folders as it
    reads run folders, so it can be rebuilt without the experiment's own folder."""
    rows = []
    for task in build_tasks(spec, Path(dest) / ".unused"):
        if task.kind == "shared":
            continue
        folder = summary_folder(dest, task)
        done = (folder / SUMMARY_FILE).exists()
        counters = json.loads((folder / SUMMARY_FILE).read_text()).get("counters") or {} if done else {}
        steps = counters.get("env_steps")
        rows.append({"id": task.id, "kind": task.kind, "env": task.env, "variant": task.variant, "method": task.method,
                     "seed": task.seed, "status": "done" if done else "pending", "env_steps": steps, "attempts": 0,
                     "error": None, "run_dir": str(folder), "warnings": []})
    counts = {s: sum(r["status"] == s for r in rows) for s in ("done", "failed", "blocked", "pending")}
    return {"counts": counts, "tasks": rows}
