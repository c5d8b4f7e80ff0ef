"""A run folder as one object, and the one rule set every resumable job checks its settings with.

A run folder (``sensei collect`` / ``explore`` / ``finetune`` / ``train``; names in :mod:`sensei.paths`)::

    config.yaml          the resolved config (a resumed run must match it, see TRAINING_RULES)
    run.json             what kind of run this is (train / collect = initial dataset D_init)
    replay/              the steps, as chunk files (sensei.data.chunks)
    checkpoints/latest.pt  agent + optimisers + normalisers + counters + RNG + the chunks it counts,
                         written atomically; checkpoints/previous.pt is the one before
    metrics.jsonl        one record per log interval; episodes.jsonl one per finished episode
    tb/                  TensorBoard events (wandb/ + wandb.json with run.logger=wandb)

The checkpoint is the truth. Re-running the same command on the same folder continues from
``checkpoints/latest.pt`` (or, when that one is unreadable, from ``previous.pt`` with a warning):
chunk files and log rows written after that checkpoint are dropped, the counters restart from it
and every env starts a fresh episode in a new stream. Without a checkpoint the run starts afresh.
``config.yaml`` and ``run.json`` are written only once the run has really started (:meth:`RunFolder.pin`),
so a typo in a command leaves the folder usable.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sensei import guard, paths
from sensei.config import (
    TRAINING_SECTIONS,
    Config,
    changed_keys,
    describe_changes,
    flat_dict,
    from_dict,
    read_config,
    save_config,
)
from sensei.errors import ConfigError, SenseiError, warn


def label_store_path(run_dir: str | os.PathLike, job: str) -> Path:
    """Where annotation job ``job`` of a run keeps its labels."""
    return Path(run_dir) / paths.ANNOTATIONS_DIR / job / paths.LABELS_FILE


def label_store_paths(run_dir: str | os.PathLike) -> list[Path]:
    """Every label store of a run folder, sorted by job name."""
    return sorted((Path(run_dir) / paths.ANNOTATIONS_DIR).glob(f"*/{paths.LABELS_FILE}"))



@dataclass(frozen=True)
class ResumeRules:
    """Which settings a resumed job may change; every resume check (run folders, pipelines, annotation
    jobs, distillation) is one of these.

    ``free`` keys change at will; ``grow`` keys may only grow, each naming the stage its growth reopens
    (in stage order); of the other keys, the ``fixed`` ones (None: every key) must stay as they were.
    Settings are flat mappings compared key by key (a key the saved side lacks was not recorded then
    and is not compared), or Configs (``configs``: the ``to_dict`` of one) compared as
    :func:`sensei.config.changed_keys` does: as the variant resolves them, within ``sections``.
    """

    free: frozenset[str] = frozenset()
    grow: Mapping[str, str] = field(default_factory=dict)
    fixed: tuple[str, ...] | None = None
    sections: tuple[str, ...] | None = None
    configs: bool = False

    def _views(self, saved: Any, mine: Any) -> tuple[Any, Any, Mapping, Mapping]:
        """(saved, mine) as compared (Configs rebuilt from their dicts with ``configs``), then as flat mappings."""
        if self.configs and not isinstance(mine, Config):
            saved, mine = from_dict(saved), from_dict(mine)
        if isinstance(mine, Config):
            return saved, mine, flat_dict(saved), flat_dict(mine)
        return saved, mine, saved, mine

    def refused(self, saved: Any, mine: Any) -> list[str]:
        """The keys whose change from ``saved`` to ``mine`` is not allowed (a shrunk ``grow`` key included)."""
        saved, mine, before, after = self._views(saved, mine)
        if isinstance(mine, Config):
            keys = changed_keys(saved, mine, sections=self.sections, allowed=self.free)
        else:
            keys = sorted(k for k in (self.fixed if self.fixed is not None else after)
                          if k in before and k not in self.free and before[k] != after.get(k))
        return [k for k in keys if k not in self.grow or after[k] < before[k]]

    def reopens(self, saved: Any, mine: Any) -> str | None:
        """The first stage that the ``grow`` keys grown from ``saved`` to ``mine`` reopen, or None."""
        _, _, before, after = self._views(saved, mine)
        return next((stage for key, stage in self.grow.items() if key in before and after[key] > before[key]),
                    None)

    def describe(self, saved: Any, mine: Any, keys: list[str]) -> str:
        """``"a.b: 1 -> 2, ..."`` for ``keys``, saying which of them can only grow."""
        saved, mine, before, after = self._views(saved, mine)
        if isinstance(mine, Config):
            text = describe_changes(saved, mine, keys)
        else:
            text = ", ".join(f"{k}: {before[k]} -> {after.get(k)}" for k in keys)
        shrunk = [k for k in keys if k in self.grow]
        return text + (f"; {', '.join(shrunk)} can only grow" if shrunk else "")

    def check(self, saved: Any, mine: Any, problem: str, fix: str) -> None:
        """A ConfigError ``problem (the changes)`` with ``fix`` when a change from ``saved`` is refused."""
        keys = self.refused(saved, mine)
        if keys:
            raise ConfigError(f"{problem} ({self.describe(saved, mine, keys)})", fix=fix)


#: What a resumed run (the trainer's, a baseline's) may change: how the same update is computed and
#: logged (re-chosen per machine), its length, and the reward model (generation 2 swaps it and continues).
TRAINING_RULES = ResumeRules(
    free=frozenset({"run.steps", "run.progress", "run.log_every", "run.checkpoint_every", "run.eval_every",
                    "run.report_every", "run.logger", "agent.threads", "agent.device", "agent.precision",
                    "agent.compile", "agent.compile_pieces", "agent.compile_cache", "agent.compile_min_updates",
                    "motif.allow_env_mismatch",
                    "motif.checkpoint"}),
    sections=TRAINING_SECTIONS)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """One checkpoint file's state; raises (ValueError, or what torch raises) when it is torn, garbled
    or not a sensei checkpoint."""
    from sensei.utils import verified_torch_load

    state = verified_torch_load(path)
    if not isinstance(state, dict) or "counters" not in state:
        raise ValueError("not a sensei checkpoint")
    return state


class RunFolder:
    """One run folder: opened and checked against a config, pinned once the run has really started, its
    checkpoints read (latest.pt, else previous.pt) and written (the replaced one kept), and rewound to
    the checkpoint a run resumes from."""

    def __init__(self, path: str | Path, rules: ResumeRules = TRAINING_RULES):
        self.path = Path(path)
        self.rules = rules

    def __truediv__(self, name: str) -> Path:
        """A file or folder of the run (``folder / paths.METRICS_FILE``)."""
        return self.path / name

    @property
    def latest(self) -> Path:
        return self.path / paths.CHECKPOINT_FILE

    @property
    def previous(self) -> Path:
        return self.path / paths.PREVIOUS_CHECKPOINT_FILE

    # -- config and manifest ---------------------------------------------------------------------
    def open(self, cfg: Config, kind: str = "train", init_from: str | Path | None = None,
             replay_sources: tuple = ()) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """Create or reopen the folder; a reopened one must have been started with a config the rules
        allow resuming with (the checkpoint's, else config.yaml's). Writes nothing but the folder;
        returns the manifest (run.json as it is, or will be once the run starts) and the checkpoint
        state to resume from (None: a fresh start)."""
        from sensei.utils import clean_tmp_files, ensure_dir

        ensure_dir(self.path)
        guard.check_free(self.path)  # a second process on the folder is refused before it reads or cleans anything
        clean_tmp_files(self.path)
        state = self.read_checkpoint()
        saved = self.saved_config(state)
        if saved is not None:
            self.rules.check(saved, cfg, f"{self.path} was started with another config",
                             "resume with the same settings or choose a new --run-dir")
        info = self.read_info()
        if info is not None:
            return info, state
        return {"kind": kind, "env": cfg.env.id, "behavior": cfg.behavior.name,
                "initial_dataset": bool(cfg.run.initial_dataset),
                "init_from": str(init_from) if init_from else None,
                "replay_sources": [str(p) for p in replay_sources],
                "created": time.strftime("%Y-%m-%dT%H:%M:%S")}, state

    def pin(self, cfg: Config, info: dict[str, Any]) -> None:
        """Write config.yaml and run.json: the run has really started (env built, first step stored)."""
        from sensei.utils import atomic_write_text

        notes = [(info.get(key) or {}).get("reason") for key in ("precision", "compile")]
        save_config(cfg, self / paths.CONFIG_FILE, notes=[f"this start: {'; '.join(n for n in notes if n)}"]
                    if any(notes) else [])
        atomic_write_text(self / paths.RUN_INFO_FILE, json.dumps(info, indent=1))

    def read_info(self) -> dict[str, Any] | None:
        """The manifest (run.json), or None when there is none yet; an unreadable one is a warning (it
        is written again when the run continues), one with entries of the wrong type a SenseiError naming
        the entry (:func:`manifest_problem`; the run would otherwise fail deep inside on it)."""
        path = self / paths.RUN_INFO_FILE
        if not path.exists():
            return None
        try:
            info = json.loads(path.read_text())
        except ValueError:
            warn(f"{path} is unreadable; it is written again when the run continues")
            return None
        problem = manifest_problem(info)
        if problem is not None:
            raise SenseiError(f"{path} is not a valid run manifest: {problem}",
                              fix=f"restore it, or `sensei doctor {self.path} --fix` moves it to "
                                  f"{self.path / paths.QUARANTINE_DIR}/ (it is written again when the run continues)")
        return info

    def saved_config(self, state: dict[str, Any] | None) -> Config | None:
        """The config the run was started with: the checkpoint's (the truth), else config.yaml's; None for
        a new run. A damaged config.yaml is a warning: it is written again when the run goes on."""
        path = self / paths.CONFIG_FILE
        if state is not None and "config" in state:
            truth = from_dict(state["config"])
            if path.exists():
                try:
                    differ = self.rules.refused(read_config(path), truth)
                    problem = f"{path} differs from the checkpoint's config ({', '.join(differ[:4])})" if differ else ""
                except ConfigError as err:
                    problem = err.problem
                if problem:
                    warn(f"{problem}; the checkpoint's config is used (config.yaml is written again)")
            return truth
        if not path.exists():
            return None
        try:
            return read_config(path)
        except ConfigError as err:
            warn(f"{err.problem}; the run has no checkpoint, so it starts afresh")
            return None

    # -- checkpoints -----------------------------------------------------------------------------
    def read_checkpoint(self, quiet: bool = False) -> dict[str, Any] | None:
        """The state of the latest readable checkpoint: latest.pt, else previous.pt (with a warning unless
        ``quiet``); None when the run has none. A SenseiError naming the fix when none is readable.
        ``state["file"]`` says which file was read."""
        problems = []
        for path in (self.latest, self.previous):
            if not path.exists():
                if path == self.latest and self.previous.exists():
                    problems.append(f"{path} is missing (a kill while it was replaced?)")
                continue
            try:
                state = load_checkpoint(path)
            except Exception as err:  # noqa: BLE001 - torch raises many kinds for a torn or garbled file
                first_line = (str(err).splitlines() or [""])[0][:100]
                problems.append(f"{path} is unreadable ({type(err).__name__}: {first_line})")
                continue
            if problems and not quiet:
                warn(f"{problems[0]}; resuming from {path} (step {state['counters']['env_steps']})")
            state["file"] = str(path)
            return state
        if problems and any("unreadable" in p for p in problems):
            raise SenseiError(f"{problems[-1]} and no earlier checkpoint is readable",
                              fix=f"`sensei doctor {self.path} --fix` moves it aside so that the run restarts "
                                  "from step 0")
        return None

    def counters(self) -> dict[str, int] | None:
        """The step counters of the latest checkpoint, or None when the run has none."""
        state = self.read_checkpoint(quiet=True)
        return None if state is None else dict(state["counters"])

    def write_checkpoint(self, state: dict[str, Any], keep_previous: bool = True) -> None:
        """Write ``state`` as latest.pt atomically; ``keep_previous``: the checkpoint it replaces becomes
        previous.pt (what :meth:`read_checkpoint` falls back to)."""
        from sensei.utils import atomic_torch_save

        def rotate() -> None:
            if keep_previous and self.latest.exists():
                self.latest.replace(self.previous)

        atomic_torch_save(self.latest, state, before_replace=rotate)

    def drop_after(self, state: dict[str, Any] | None) -> None:
        """Make the folder match the checkpoint ``state`` a run resumes from (None: a fresh start): delete
        the replay chunks and log rows it does not count, and move an unreadable latest.pt aside when
        ``state`` is previous.pt's."""
        self._drop_uncounted(state)
        if state is not None and Path(state["file"]) != self.latest and self.latest.exists():
            warn(f"moved the unreadable {paths.CHECKPOINT_FILE} to {self.quarantine(self.latest)}")

    def quarantine(self, path: Path) -> Path:
        """Move ``path`` (inside the folder) to ``quarantine/<its relative path>``, never overwriting; returns
        where it went."""
        import shutil

        target = self / paths.QUARANTINE_DIR / path.relative_to(self.path)
        n = 0
        while target.exists():
            n += 1
            target = target.with_name(f"{path.name}.{n}")
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(path), str(target))
        return target

    def _drop_uncounted(self, state: dict[str, Any] | None) -> None:
        from sensei.data.replay import prune
        from sensei.utils import truncate_jsonl

        replay = None if state is None else state.get("replay")
        if replay is not None and "chunks" not in replay:
            return  # a checkpoint written before chunks were counted: keep everything
        if state is None or replay is not None:  # a model-free baseline's checkpoint counts no replay
            deleted, missing = prune(self.path, None if state is None else replay["chunks"])
            if deleted:
                print(f"dropped {len(deleted)} replay chunk(s) written after "
                      f"{'the checkpoint' if state else 'the start of a run that never checkpointed'}", flush=True)
            if missing:
                warn(f"{missing} replay chunk(s) counted by the checkpoint are missing (quarantined?); "
                     "continuing without them")
        step = 0 if state is None else state["counters"]["env_steps"]
        for name in (paths.METRICS_FILE, paths.EPISODES_FILE):
            truncate_jsonl(self / name, "env_steps", step)


#: The entries of run.json and their types (None: may be null); others are kept as they are.
MANIFEST_TYPES: dict[str, tuple[type, ...]] = {
    "kind": (str,), "env": (str,), "behavior": (str,), "initial_dataset": (bool,), "init_from": (str, type(None)),
    "replay_sources": (list,), "created": (str,), "precision": (dict,), "compile": (dict,)}


def manifest_problem(info: object) -> str | None:
    """What is wrong with a run.json's content (an entry of the wrong type), or None."""
    if not isinstance(info, dict):
        return f"it holds a JSON {type(info).__name__}, not an object"
    for key, types in MANIFEST_TYPES.items():
        if key in info and not isinstance(info[key], types):
            want = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            return f"{key!r} must be {want}, got {type(info[key]).__name__} {info[key]!r:.40}"
    bad = [p for p in info.get("replay_sources") or [] if not isinstance(p, str)]
    if bad:
        return f"'replay_sources' must be a list of paths, got {bad[0]!r:.40}"
    return None
