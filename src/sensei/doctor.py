"""``sensei doctor RUN [--fix]``: check every file of a run (or pipeline) folder; with ``--fix``, repair.

What is checked, and what ``--fix`` does with a damaged file:

* ``config.yaml``: restored from the checkpoint's copy (or moved to quarantine when there is none)
* ``run.json``, ``relabel.json``: moved to quarantine (written again / every chunk relabelled)
* ``checkpoints/latest.pt`` and ``previous.pt``: moved to quarantine (the run resumes from the other
  one, or restarts from step 0)
* every replay chunk: moved to quarantine (the run resumes without it, with a warning)
* every label store: moved to quarantine (the job starts again)
* ``metrics.jsonl`` / ``episodes.jsonl``: rewritten without their unreadable lines
* reward-model folders (``motif*/``): reported (``sensei distill`` on the same folder repairs them)
* leftovers of interrupted atomic writes: deleted

Quarantined files keep their relative path under ``RUN/quarantine/``. A pipeline folder is checked
with every run folder in it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sensei import paths
from sensei.config import from_dict, read_config, save_config
from sensei.errors import ConfigError, SenseiError
from sensei.rundir import RunFolder, label_store_paths, load_checkpoint, manifest_problem

FIX_QUARANTINE = f"move it to {paths.QUARANTINE_DIR}/"


@dataclass
class Finding:
    """One damaged file: what is wrong, what ``--fix`` does (None: nothing automatic) and how."""

    path: Path
    problem: str
    fix: str | None = None
    repair: Callable[[], None] | None = None
    fixed: bool = False

    def line(self) -> str:
        """The report line: the file (once: a problem may name it already), what is wrong, what is done."""
        action = ("fixed: " if self.fixed else "fix: ") + self.fix if self.fix else "repair by hand"
        what = self.problem if str(self.path) in self.problem else f"{self.path}: {self.problem}"
        return f"{what} -> {action}"


def _quarantine_finding(run_dir: Path, path: Path, problem: str) -> Finding:
    return Finding(path, problem, FIX_QUARANTINE, lambda: RunFolder(run_dir).quarantine(path))


def check_run_dir(run_dir: Path) -> tuple[int, list[Finding]]:
    """(files checked, findings) of one run folder."""
    checked, findings = 0, []
    states: dict[str, dict | None] = {}
    for name in (paths.CHECKPOINT_FILE, paths.PREVIOUS_CHECKPOINT_FILE):
        path = run_dir / name
        if path.exists():
            checked += 1
            states[name] = _load_checkpoint(path)
            if states[name] is None:
                findings.append(_quarantine_finding(run_dir, path, "unreadable checkpoint"))
    good_state = next((s for s in states.values() if s is not None and "config" in s), None)

    config = run_dir / paths.CONFIG_FILE
    if config.exists():
        checked += 1
        try:
            read_config(config)
        except ConfigError as err:
            problem = err.problem
            if good_state is not None:
                cfg = from_dict(good_state["config"])
                findings.append(Finding(config, problem, "write it again from the checkpoint's config",
                                        lambda: save_config(cfg, config)))
            else:
                findings.append(_quarantine_finding(run_dir, config, problem))

    for name in (paths.RUN_INFO_FILE, paths.RELABEL_MANIFEST_FILE, paths.REANNOTATE_STATE_FILE):
        path = run_dir / name
        if path.exists():
            checked += 1
            try:
                content = json.loads(path.read_text())
            except (OSError, ValueError) as err:
                findings.append(_quarantine_finding(run_dir, path, f"not valid JSON ({err})"))
                continue
            problem = manifest_problem(content) if name == paths.RUN_INFO_FILE else None
            if problem is not None:
                findings.append(_quarantine_finding(run_dir, path, f"not a valid run manifest: {problem}"))

    n, more, acted = _check_chunks(run_dir)
    checked, findings = checked + n, findings + more
    name = next((n for n, s in states.items() if s is not None), None)
    finding = _check_counters(run_dir, run_dir / name if name else None, states.get(name), acted,
                              {f.path for f in more})
    if finding is not None:
        findings.append(finding)
    n, more = _check_label_stores(run_dir)
    checked, findings = checked + n, findings + more
    for name in (paths.METRICS_FILE, paths.EPISODES_FILE):
        path = run_dir / name
        if path.exists():
            checked += 1
            finding = _check_jsonl(path)
            if finding is not None:
                findings.append(finding)
    for folder in sorted(run_dir.glob(f"{paths.MOTIF_DIR}*")):
        if (folder / paths.MOTIF_METADATA_FILE).exists() or (folder / paths.MOTIF_WEIGHTS_FILE).exists():
            checked += 1
            finding = _check_reward_model(folder)
            if finding is not None:
                findings.append(finding)
    tmp = [p for p in run_dir.rglob(".*.tmp") if paths.QUARANTINE_DIR not in p.relative_to(run_dir).parts]
    for path in tmp:
        findings.append(Finding(path, "leftover of an interrupted write", "delete it",
                                lambda p=path: p.unlink(missing_ok=True)))
    return checked, findings


def _load_checkpoint(path: Path) -> dict | None:
    try:
        return load_checkpoint(path)
    except Exception:  # noqa: BLE001 - torch raises many kinds for a torn or garbled file
        return None


def _check_chunks(run_dir: Path) -> tuple[int, list[Finding], dict[Path, int]]:
    """(chunks checked, findings, acted steps (not is_first) of each readable chunk)."""
    from sensei.data.chunks import list_chunks
    from sensei.data.reader import StepReadError, read_chunk_file

    findings, acted = [], {}
    chunk_paths = list_chunks(run_dir)
    for path in chunk_paths:
        try:
            data = read_chunk_file(path, whole=True)
            if "is_first" not in data or "frame_mask" not in data:
                raise StepReadError("it lacks is_first / frame_mask")
            if any(len(v) != len(data["is_first"]) for k, v in data.items() if not k.startswith("frames/")):
                raise StepReadError("its arrays have different lengths")
            acted[path] = int((~data["is_first"].astype(bool)).sum())
        except StepReadError as err:
            findings.append(_quarantine_finding(run_dir, path, err.problem))
    return len(chunk_paths), findings, acted


def _check_counters(run_dir: Path, checkpoint: Path | None, state: dict | None, acted: dict[Path, int],
                    damaged: set[Path]) -> Finding | None:
    """The checkpoint's env steps against the replay. One writer leaves every chunk written before its
    checkpoint counted by it (the chunks written after it are dropped when the run resumes: not a
    problem); chunks the checkpoint does not count that are older than it were written by another
    process on the same folder at the same time, and the replay no longer matches the training."""
    from sensei.data.chunks import chunk_path

    counted = ((state or {}).get("replay") or {}).get("chunks")
    if checkpoint is None or not isinstance(counted, dict) or "counters" not in state:
        return None  # no checkpoint, a model-free baseline's, or one written before chunks were counted
    written = checkpoint.stat().st_mtime_ns
    own = {chunk_path(run_dir, stream, seq) for stream, n in counted.items() for seq in range(int(n))}
    held = sum(acted.get(path, 0) for path in own)
    missing = [p for p in own if p not in acted and p not in damaged
               and not (run_dir / paths.QUARANTINE_DIR / p.relative_to(run_dir)).exists()]
    foreign = [p for p in acted if p not in own and p.stat().st_mtime_ns < written]
    if not foreign:
        return None
    steps = int(state["counters"].get("env_steps", 0))
    gone = f"; {len(missing)} chunk(s) it counts are missing" if missing else ""
    return Finding(checkpoint,
                   f"the checkpoint counts {steps} env steps (its chunks hold {held}), but the replay holds "
                   f"{sum(acted[p] for p in foreign)} more steps in {len(foreign)} chunk(s) it does not count, "
                   f"written before it{gone}: two processes ran in this folder at once (or it was copied without "
                   "its file times), and its replay no longer matches its training; start again in a new "
                   "--run-dir")


def _check_label_stores(run_dir: Path) -> tuple[int, list[Finding]]:
    from sensei.labeling.store import LabelStore

    findings = []
    stores = label_store_paths(run_dir)
    for path in stores:
        try:
            LabelStore(path, readonly=True).close()
        except SenseiError as err:
            findings.append(_quarantine_finding(run_dir, path, err.problem))
    return len(stores), findings


def _check_jsonl(path: Path) -> Finding | None:
    lines = path.read_text(errors="replace").splitlines()
    good, bad = [], 0
    for line in lines:
        try:
            json.loads(line)
            good.append(line)
        except ValueError:
            bad += bool(line.strip())
    if not bad:
        return None
    from sensei.utils import atomic_write_text

    return Finding(path, f"{bad} unreadable line(s)", "rewrite it without them",
                   lambda: atomic_write_text(path, "".join(line + "\n" for line in good)))


def _check_reward_model(folder: Path) -> Finding | None:
    from sensei.motif.model import load_reward_model

    try:
        load_reward_model(folder)
    except SenseiError as err:
        return Finding(folder, err.problem, None)
    except (OSError, ValueError, RuntimeError) as err:
        return Finding(folder, (str(err).splitlines() or [""])[0], None)
    return None


def run_folders(root: Path) -> list[Path]:
    """``root`` and, for a pipeline folder, every run folder in it."""
    folders = [root]
    if (root / paths.PIPELINE_STATE_FILE).exists():
        folders += [root / paths.COLLECT_DIR]
        for parent in (paths.EXPLORE_DIR, paths.FINETUNE_DIR):
            folders += sorted(p for p in (root / parent).glob("*") if p.is_dir())
    return [f for f in folders if f.is_dir()]


def doctor(root: str | Path, fix: bool = False, log=print) -> list[Finding]:
    """Check every file under ``root`` (a run or pipeline folder); with ``fix``, repair what can be.
    Returns the findings (``fixed`` set on those repaired)."""
    root = Path(root)
    if not root.is_dir():
        raise SenseiError(f"{root} is not a folder; pass a run or pipeline folder")
    checked, findings = 0, []
    if (root / paths.PIPELINE_STATE_FILE).exists():
        checked += 1
        try:
            json.loads((root / paths.PIPELINE_STATE_FILE).read_text())
        except (OSError, ValueError) as err:
            findings.append(_quarantine_finding(root, root / paths.PIPELINE_STATE_FILE, f"not valid JSON ({err})"))
    for folder in run_folders(root):
        n, more = check_run_dir(folder)
        checked, findings = checked + n, findings + more
    for finding in findings:
        if fix and finding.repair is not None:
            finding.repair()
            finding.fixed = True
        log(finding.line())
    left = [f for f in findings if not f.fixed]
    hint = " (run again with --fix)" if any(f.repair for f in left) else ""
    log(f"checked {checked} files: {len(findings)} problem(s), {len(findings) - len(left)} fixed{hint}")
    return findings


def register(sub) -> None:
    """Add ``sensei doctor``."""
    import argparse

    p = sub.add_parser("doctor", help="check every file of a run or pipeline folder; --fix repairs or quarantines",
                       description=__doc__.replace("``", ""), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, help="a run folder or a pipeline folder")
    p.add_argument("--fix", action="store_true", help="repair what can be: quarantine damaged files, restore "
                                                      "config.yaml from the checkpoint, drop torn log lines")
    p.set_defaults(func=_doctor)


def _doctor(args) -> int:
    findings = doctor(args.run_dir, fix=args.fix)
    return 1 if any(not f.fixed for f in findings) else 0
