"""Byte-equal run folders before and after a refactor: the same fixed jobs on two source trees, compared.

    git archive HEAD | tar -x -C /tmp/before                       # the tree to compare against
    python benchmarks/byte_equal.py run --src /tmp/before/src --out /tmp/be/before
    python benchmarks/byte_equal.py run --src src --out /tmp/be/after
    python benchmarks/byte_equal.py compare /tmp/be/before /tmp/be/after

``run`` plays :data:`JOBS` (debug sizes, one thread, a few hundred steps): p2e trained and resumed
further, SB3 RND with evaluation, collect -> oracle annotate -> distill -> SENSEI explore with a
scorer and evaluation -> eval (task policy with a video, the exploration policy) -> finetune ->
report -> reannotate, and a symbolic p2e run with an eval video; plus every command's ``--help``.
Every job runs in the same folder (:data:`WORK`, moved to ``out`` at the end), so the absolute
paths a run stores (``motif.checkpoint``) are the same for both trees. uuid4 (replay stream and
episode ids) is drawn from a seeded generator of its own, so the ids, and what is sampled by them,
repeat; nothing else is patched.

``compare`` checks every file byte for byte. Files that legitimately embed wall-clock times are
compared on what remains once the times are left out, and listed as such: run.json's ``created``,
metrics.jsonl's ``fps`` / ``updates_per_s``, R_psi's metadata ``created``, the label stores'
``created`` / ``updated`` / ``started`` / ``finished`` columns (SQLite pages), the ``.lock`` files' pid and
start time, relabel.json's chunk mtimes, an SB3 model's start time and cloudpickled spaces,
TensorBoard event files (wall times and the host in the name: compared as their scalar series
without the speeds). ``sensei eval`` seeds torch's sampling since session 9 (issue 33); trees before that do
not, so against one of them its eval.json and videos are listed apart, not as problems. A config key
the new tree added (:data:`NEW_KEYS`) is left out of config.yaml and of the config a checkpoint holds
(loaded, every tensor compared by its bytes).
Exit status 1 when anything else differs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

# (name, sensei arguments); each runs in the work folder, in order.
_COMMON = ["--preset", "debug", "--set", "agent.threads=1", "--set", "run.progress=false"]
JOBS: list[tuple[str, list[str]]] = [
    ("p2e", ["train", "--run-dir", "p2e", "--behavior", "p2e", "--steps", "96", *_COMMON,
             "--set", "run.checkpoint_every=32", "--set", "run.eval_every=48"]),
    ("p2e-resumed", ["train", "--run-dir", "p2e", "--behavior", "p2e", "--steps", "160", *_COMMON,
                     "--set", "run.checkpoint_every=32", "--set", "run.eval_every=48"]),
    ("rnd", ["train", "--run-dir", "rnd", "--behavior", "rnd", "--steps", "256", *_COMMON,
             "--set", "baseline.n_steps=64", "--set", "baseline.batch_size=32", "--set", "run.eval_every=128",
             "--set", "run.checkpoint_every=128"]),
    ("collect", ["collect", "--run-dir", "collect", "--steps", "160", *_COMMON]),
    ("annotate", ["annotate", "collect", "--annotator", "oracle", "--pairs", "40", "--same-episode", "--no-progress"]),
    ("distill", ["distill", "collect", "--epochs", "2", "--no-progress"]),
    ("explore", ["explore", "--run-dir", "sensei", "--motif", "collect/motif", "--steps", "128", *_COMMON,
                 "--set", "run.eval_every=64", "--set", "run.eval_episodes=2"]),
    ("eval-task", ["eval", "sensei", "--episodes", "2", "--video"]),
    ("eval-explore", ["eval", "sensei", "--policy", "explore", "--episodes", "1"]),
    ("finetune", ["finetune", "sensei", "--steps", "64", "--set", "agent.threads=1", "--set", "run.progress=false"]),
    ("report", ["report", "sensei", "--out", "report"]),
    ("reannotate", ["reannotate", "sensei", "--steps", "32", "--pairs", "20", "--epochs", "2", "--no-progress",
                    "--set", "annotate.same_episode=true"]),
    ("symbolic", ["train", "--run-dir", "symbolic", "--behavior", "p2e", "--steps", "96", *_COMMON,
                  "--set", "env.obs=symbolic", "--set", "run.eval_every=48"]),
    ("eval-symbolic", ["eval", "symbolic", "--episodes", "1", "--video"]),
]
#: Where every job runs, for either tree: the absolute paths a run stores are the same.
WORK = Path(tempfile.gettempdir()) / "sensei-byte-equal.work"
COMMANDS = ["envs", "env-check", "train", "explore", "collect", "finetune", "config", "annotate", "distill",
            "relabel", "plot-reward", "reannotate", "pipeline", "demo", "report", "eval", "experiment", "doctor"]

# What the child process runs: sensei's CLI with uuid4 drawn from a generator of its own.
_CHILD = """
import random, sys, uuid
_ids = random.Random(20260101)
uuid.uuid4 = lambda: uuid.UUID(int=_ids.getrandbits(128), version=4)
from sensei.cli import main
sys.argv[0] = "sensei"
raise SystemExit(main(sys.argv[1:]))
"""


def run(src: Path, out: Path) -> int:
    """Play every job with the sensei of ``src``; the folders end up in ``out``."""
    work = WORK
    for path in (work, out):
        shutil.rmtree(path, ignore_errors=True)
    work.mkdir(parents=True)
    env = {**os.environ, "PYTHONPATH": str(src.resolve()), "SENSEI_PROGRESS_EVERY": "100000",
           "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}
    log = open(work / "jobs.log", "w")
    for name, args in JOBS:
        print(f"[byte_equal] {name}: sensei {' '.join(args)}", flush=True)
        log.write(f"## {name}\n")
        log.flush()
        done = subprocess.run([sys.executable, "-c", _CHILD, *args], cwd=work, env=env, stdout=log,
                              stderr=subprocess.STDOUT)
        if done.returncode != 0:
            print(f"[byte_equal] {name} failed (exit {done.returncode}); see {work / 'jobs.log'}", flush=True)
            return 1
    help_dir = work / "help"
    help_dir.mkdir()
    for command in ["", *COMMANDS]:
        text = subprocess.run([sys.executable, "-c", _CHILD, *([command] if command else []), "--help"], cwd=work,
                              env={**env, "COLUMNS": "100"}, capture_output=True, text=True).stdout
        (help_dir / f"{command or 'sensei'}.txt").write_text(text)
    log.close()
    (work / "jobs.log").unlink()  # progress lines hold times
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(work), str(out))
    return 0


def _json_without(path: Path, keys: set[str]) -> object:
    data = json.loads(path.read_text())
    return {k: v for k, v in data.items() if k not in keys} if isinstance(data, dict) else data


def _jsonl_without(path: Path, keys: set[str]) -> list[object]:
    return [{k: v for k, v in json.loads(line).items() if k not in keys}
            for line in path.read_text().splitlines() if line.strip()]


def _sqlite_rows(path: Path) -> dict[str, list[tuple]]:
    """Every table's rows with the time columns left out."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        out = {}
        for (table,) in con.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name"):
            cols = [row[1] for row in con.execute(f"PRAGMA table_info({table})")
                    if row[1] not in ("created", "updated", "started", "finished")]
            rows = list(con.execute(f"SELECT {', '.join(cols)} FROM {table} ORDER BY rowid"))
            if table == "meta":  # key/value rows: the job's creation time is one of them
                rows = [row for row in rows if row[0] not in ("created", "updated")]
            out[table] = rows
        return out
    finally:
        con.close()


def _tb_scalars(folder: Path) -> list[tuple]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    scalars = []
    for events in sorted(folder.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        scalars += [(tag, e.step, e.value) for tag in sorted(acc.Tags()["scalars"]) for e in acc.Scalars(tag)
                    if tag not in ("fps", "updates_per_s", "time/fps")]
    return sorted(scalars)


#: Config keys the "after" tree added (with their default): config.yaml and the checkpoints' config hold
#: them too, and are compared without them. Issue 33 added ``run.eval_seed`` (10000, the old literal);
#: issue 31 ``run.eval_actions`` ("mode", the old behaviour).
NEW_KEYS = {"run.eval_seed": 10_000, "run.eval_actions": "mode"}


def _yaml_without_new_keys(path: Path) -> object:
    import yaml

    data = yaml.safe_load(path.read_text())
    for key in NEW_KEYS:
        section, name = key.split(".")
        (data.get(section) or {}).pop(name, None)
    return data, [line for line in path.read_text().splitlines() if line.startswith("#")]


def _plain(obj: object) -> object:
    """A torch checkpoint's content as comparable plain data (tensors as bytes), without the new keys."""
    import numpy as np
    import torch

    if isinstance(obj, dict):
        out = {k: _sb3_members(v) if k == "sb3" else _plain(v) for k, v in obj.items()}
        if "config" in out and isinstance(out["config"], dict):
            for key in NEW_KEYS:
                section, name = key.split(".")
                (out["config"].get(section) or {}).pop(name, None)
        return out
    if isinstance(obj, (list, tuple)):
        return type(obj)(_plain(v) for v in obj)
    if isinstance(obj, torch.Tensor):
        return ("tensor", str(obj.dtype), tuple(obj.shape), obj.detach().cpu().contiguous().numpy().tobytes())
    if isinstance(obj, np.ndarray):
        return ("array", str(obj.dtype), obj.shape, obj.tobytes())
    return obj


def _sb3_members(blob: bytes) -> dict[str, object]:
    """An SB3 model's zip: every member, its ``data`` without the start time and the cloudpickled
    objects (spaces with their own RNG state, classes), which differ between processes."""
    import io
    import zipfile

    archive = zipfile.ZipFile(io.BytesIO(blob))
    out: dict[str, object] = {name: archive.read(name) for name in archive.namelist() if name != "data"}
    data = json.loads(archive.read("data"))
    out["data"] = {k: v for k, v in data.items()
                   if k != "start_time" and not (isinstance(v, dict) and ":serialized:" in v)}
    return out


def _lock_command(path: Path) -> object:
    return json.loads(path.read_text()).get("command")


def _relabel_without_mtimes(path: Path) -> object:
    data = json.loads(path.read_text())
    for entry in (data.get("chunks") or {}).values():
        if isinstance(entry, dict):
            entry.pop("file", None)
    return data


def _torch_without_new_keys(path: Path) -> object:
    import torch

    return _plain(torch.load(path, map_location="cpu", weights_only=False))


#: file name -> (why its bytes may differ, what is compared instead)
_TIMED = {
    "run.json": ("the start time 'created'", lambda p: _json_without(p, {"created"})),
    "metrics.jsonl": ("speeds 'fps', 'updates_per_s'", lambda p: _jsonl_without(p, {"fps", "updates_per_s"})),
    "metadata.json": ("R_psi's training time 'created'", lambda p: _json_without(p, {"created"})),
    ".lock": ("the holder's pid and start time", _lock_command),
    "relabel.json": ("the chunk files' size and mtime ('file')", _relabel_without_mtimes),
}


def compare(before: Path, after: Path) -> int:
    """Every file of ``before`` against ``after``; prints the differences, returns 0 when there are none."""
    files_b = {p.relative_to(before) for p in before.rglob("*") if p.is_file()}
    files_a = {p.relative_to(after) for p in after.rglob("*") if p.is_file()}
    tb_dirs = sorted({rel.parent for rel in files_b | files_a if rel.name.startswith("events.out.tfevents.")})
    problems, normalised, unseeded, equal = [], [], [], 0
    for rel in sorted(files_b ^ files_a):
        if not rel.name.startswith("events.out.tfevents.") and not rel.name.endswith(("-shm", "-wal")):
            problems.append(f"only in {'before' if rel in files_b else 'after'}: {rel}")
    for rel in sorted(files_b & files_a):
        b, a = before / rel, after / rel
        if b.read_bytes() == a.read_bytes():
            equal += 1
            continue
        if rel.name in _TIMED:
            why, view = _TIMED[rel.name]
        elif rel.name == "config.yaml":
            why, view = f"the new key(s) {', '.join(NEW_KEYS)}", _yaml_without_new_keys
        elif rel.suffix == ".pt":
            why, view = (f"the new key(s) {', '.join(NEW_KEYS)} in the config it holds (an SB3 model: without "
                         "its start time and cloudpickled spaces)", _torch_without_new_keys)
        elif rel.suffix == ".sqlite":
            why, view = "the rows' 'created'/'updated' times", _sqlite_rows
        elif rel.parts[-3:-2] == ("eval",) or "eval" in rel.parts[:-1]:
            unseeded.append(str(rel))
            continue
        else:
            problems.append(f"differs: {rel}")
            continue
        if view(b) == view(a):
            normalised.append(f"{rel} (equal without {why})")
        else:
            problems.append(f"differs beyond {why}: {rel}")
    for folder in tb_dirs:
        if _tb_scalars(before / folder) == _tb_scalars(after / folder):
            normalised.append(f"{folder}/events.* (the same scalar series; file names and wall times differ)")
        else:
            problems.append(f"TensorBoard scalars differ: {folder}")
    print(f"{equal} files byte-equal, {len(normalised)} equal once their times are left out, "
          f"{len(problems)} problems")
    for line in normalised:
        print("  timed:", line)
    for line in unseeded:
        print("  eval (unseeded before session 9, so compared apart):", line)
    for line in problems:
        print("  PROBLEM:", line)
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    play = sub.add_parser("run", help="play the jobs with one source tree")
    play.add_argument("--src", type=Path, required=True, help="the src/ folder whose sensei runs the jobs")
    play.add_argument("--out", type=Path, required=True, help="where the folders go")
    both = sub.add_parser("compare", help="compare two outputs of `run`")
    both.add_argument("before", type=Path)
    both.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.what == "run":
        return run(args.src, args.out)
    return compare(args.before, args.after)


if __name__ == "__main__":
    raise SystemExit(main())
