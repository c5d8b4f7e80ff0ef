"""The whole SENSEI pipeline in one folder: collect -> annotate -> distill -> explore -> finetune -> report.

Layout of a pipeline folder ``P``::

    P/pipeline.json            the resolved config and which stages are complete
    P/collect/                 D_init, collected with Plan2Explore (a run folder)
    P/collect/annotations/     the label store(s)
    P/motif/                   R_psi (sensei distill)
    P/explore/<method>-s<seed>/  exploration runs: sensei and the baselines
    P/finetune/<method>-s<seed>/ downstream task learning from each explored world model
                               (and ``scratch-s<seed>``: DreamerV3 from scratch)
    P/report/report.md         the report and its plots

The phases made of stages live here: :func:`pipeline`, :func:`demo` and :func:`reannotate` (generation 2).
Every stage calls a phase function of :mod:`sensei.phases` (each resumable on its own) through one
:class:`StageTracker`; a complete stage is skipped, an interrupted one is re-run and resumes where it
stopped, a stage that produced nothing (no labelled pair) fails instead of being marked done. More
steps (or distillation epochs) on a finished pipeline extend it (:data:`PIPELINE_RULES`). Generation 2
(:func:`reannotate`) uses the same tracker.
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sensei import guard, paths
from sensei.config import Changes, Config, apply_changes, load_config, read_config, to_dict, typed_changes
from sensei.config.behaviors import SEMANTIC_BEHAVIORS
from sensei.config.variants import reward_options
from sensei.errors import SenseiError
from sensei.labeling.store import unlabelled_pairs
from sensei.motif.sources import label_stores
from sensei.phases import Folder, annotate, check_call, collect, distill, explore, finetune, section_changes, train
from sensei.report.markdown import write_report
from sensei.report.pictures import run_pictures
from sensei.report.plots import plot_curves
from sensei.results import PipelineResult, ReannotateResult
from sensei.rundir import ResumeRules, RunFolder, label_store_path
from sensei.utils import atomic_write_text, ensure_dir, read_jsonl

STAGES = ("collect", "annotate", "distill", "explore", "finetune", "report")
#: A resumed pipeline may change how it runs, not what it computes; more steps or epochs (never fewer)
#: extend it: the stage they reopen and every later one run again (each resumes and does only what is new).
PIPELINE_RULES = ResumeRules(
    free=frozenset({"run.progress", "annotate.progress", "agent.threads", "agent.device", "annotate.concurrency",
                    "annotate.limit", "annotate.rate_limit", "annotate.timeout", "annotate.retries"}),
    grow={"pipeline.collect_steps": "collect", "distill.epochs": "distill", "pipeline.explore_steps": "explore",
          "pipeline.finetune_steps": "finetune"},
    configs=True)


class StageTracker:
    """Which stages of a multi-stage job are complete, in one JSON file next to the job's folders.

    ``settings`` (plain data) are stored with the stages once the first stage is complete (a command
    that fails before that, e.g. on a typo, pins nothing); reopening with settings that ``rules`` refuse
    is refused, so that stages computed under one setting are never mixed with another's; a growth the
    rules allow reopens its stage (that stage and the later ones are run again).
    """

    def __init__(self, path: str | Path, settings: dict[str, Any], label: str, rules: ResumeRules | None = None,
                 announce_skips: bool = True):
        self.path, self.label, self.announce_skips = Path(path), label, announce_skips
        self.settings, self.done = settings, []
        if self.path.exists():
            saved = self._read()
            rules = rules or ResumeRules()  # every setting as it was
            rules.check(saved["settings"], settings, f"{self.path.parent} holds a {label} with other settings",
                        "re-run it with the same ones or choose a new --run-dir")
            self.done = list(saved["done"])
            first = rules.reopens(saved["settings"], settings)
            if first is None:
                self.settings = saved["settings"]
            elif first in self.done:
                print(f"[{label}] extending from stage {first!r}", flush=True)
                self.done = self.done[: self.done.index(first)]

    @classmethod
    def saved_settings(cls, path: str | Path) -> dict[str, Any] | None:
        """The settings stored in the stage file ``path``, or None when there is none yet."""
        return cls._read_file(Path(path))["settings"] if Path(path).exists() else None

    def _read(self) -> dict[str, Any]:
        return self._read_file(self.path)

    @staticmethod
    def _read_file(path: Path) -> dict[str, Any]:
        try:
            saved = json.loads(path.read_text())
            if not isinstance(saved, dict) or not {"settings", "done"} <= set(saved):
                raise ValueError("not a stage file")
            return saved
        except (OSError, ValueError) as err:
            raise SenseiError(f"{path} is unreadable ({err})", fix="delete it to re-check every stage (each "
                              "finished stage is found complete again and skipped quickly)") from err

    def save(self) -> None:
        """Write settings and completed stages atomically."""
        atomic_write_text(self.path, json.dumps({"settings": self.settings, "done": self.done}, indent=1))

    def run(self, stages: list[tuple[str, Callable[[], None]]], skip: dict[str, str] | None = None) -> None:
        """Run every stage not yet complete, in order, marking each done as it finishes; a stage in ``skip``
        (name -> why) has nothing to do with these settings and is marked done without running."""
        for name, stage in stages:
            prefix = f"[{self.label}:{name}]"
            if name in self.done:
                if self.announce_skips:
                    print(f"{prefix} complete, skipped", flush=True)
                continue
            if name in (skip or {}):
                print(f"{prefix} not needed ({(skip or {})[name]})", flush=True)
            else:
                print(f"{prefix} running", flush=True)
            try:
                if name not in (skip or {}):
                    stage()
            except SenseiError as err:
                raise SenseiError(f"{self.label} stage {name!r} failed: {err} "
                                  "(fix the cause and re-run; finished stages are kept)") from err
            self.done.append(name)
            self.save()


class Pipeline:
    """Runs the stages for the resolved ``cfg`` (its ``pipeline``, ``annotate`` and ``distill`` sections,
    and the training sections for every run) in ``root``; :meth:`run` resumes."""

    def __init__(self, root: str | Path, cfg: Config):
        self.root = Path(root)
        self.cfg = cfg
        guard.check_free(self.root, "pipeline folder")
        self.tracker = StageTracker(self.root / paths.PIPELINE_STATE_FILE, to_dict(cfg), "pipeline",
                                    rules=PIPELINE_RULES)

    # -- folders ---------------------------------------------------------------------------
    @property
    def collect_dir(self) -> Path:
        return self.root / paths.COLLECT_DIR

    @property
    def motif_dir(self) -> Path:
        return self.root / paths.MOTIF_DIR

    def methods(self) -> list[str]:
        """SENSEI first, then the baselines."""
        return ["sensei"] + [b for b in self.cfg.pipeline.baselines if b != "sensei"]

    def explore_dir(self, method: str, seed: int) -> Path:
        return self.root / paths.EXPLORE_DIR / paths.method_dir_name(method, seed)

    def finetune_dir(self, method: str, seed: int) -> Path:
        return self.root / paths.FINETUNE_DIR / paths.method_dir_name(method, seed)

    def _seeded(self, seed: int) -> Config:
        cfg = copy.deepcopy(self.cfg)
        cfg.run.seed = cfg.env.seed = int(seed)
        return cfg

    # -- running ---------------------------------------------------------------------------
    def run(self) -> PipelineResult:
        """Run every stage not yet complete; returns the report's path and the run folders."""
        ensure_dir(self.root)
        with guard.hold(self.root, "pipeline folder"), guard.sigterm_as_interrupt():  # its stages lock their own
            skip = {} if self.cfg.pipeline.finetune_steps > 0 else {"finetune": "--finetune-steps 0"}
            stages = {"collect": self._stage_collect, "annotate": self._stage_annotate, "distill": self._stage_distill,
                      "explore": self._stage_explore, "finetune": self._stage_finetune, "report": self._stage_report}
            self.tracker.run([(name, stages[name]) for name in STAGES], skip=skip)
        seeds = self.cfg.pipeline.seeds
        finetune = ({m: [self.finetune_dir(m, s) for s in seeds] for m in self.methods() + ["scratch"]}
                    if self.cfg.pipeline.finetune_steps > 0 else {})
        return PipelineResult(self.root, self.root / paths.REPORT_DIR / paths.REPORT_FILE,
                              {m: [self.explore_dir(m, s) for s in seeds] for m in self.methods()}, finetune)

    def _stage_collect(self) -> None:
        collect(self.collect_dir, self._seeded(self.cfg.pipeline.seeds[0]), steps=self.cfg.pipeline.collect_steps)

    def _stage_annotate(self) -> None:
        result = annotate(self.collect_dir, self.cfg)
        if result.done == 0:
            raise SenseiError(f"no pair of {self.collect_dir} was labelled ({result.invalid} invalid, {result.pending} "
                              "pending): collect more steps (--collect-steps) so that steps of different episodes can "
                              "be paired, or allow pairs within one episode (--set annotate.same_episode=true)")
        for path, pending in unlabelled_pairs(self.collect_dir).items():
            raise SenseiError(f"{pending} pairs of {path} are still unlabelled (requests failed); "
                              "re-run the pipeline to retry them")

    def _stage_distill(self) -> None:
        distill(self.collect_dir, self.cfg, out=self.motif_dir, progress=self.cfg.run.progress)

    def _stage_explore(self) -> None:
        steps = self.cfg.pipeline.explore_steps
        for seed in self.cfg.pipeline.seeds:
            cfg = self._seeded(seed)
            for method in self.methods():
                run_dir = self.explore_dir(method, seed)
                print(f"[pipeline:explore] {method} seed {seed} -> {run_dir}", flush=True)
                if method in SEMANTIC_BEHAVIORS:
                    explore(run_dir, cfg, motif=self.motif_dir, behavior=method, steps=steps)
                else:
                    train(run_dir, cfg, behavior=method, steps=steps)

    def _stage_finetune(self) -> None:
        p = self.cfg.pipeline
        if p.finetune_steps <= 0:
            return
        common: dict[str, Any] = dict(steps=p.finetune_steps, task=p.task,
                                      overrides={"run.progress": self.cfg.run.progress})
        for seed in p.seeds:
            for method in self.methods():
                finetune(self.explore_dir(method, seed), out=self.finetune_dir(method, seed), **common)
            finetune(self.explore_dir("sensei", seed), scratch=True, out=self.finetune_dir("scratch", seed),
                     **common)

    def _stage_report(self) -> None:
        p = self.cfg.pipeline
        out = self.root / paths.REPORT_DIR
        explore = {m: [self.explore_dir(m, seed) for seed in p.seeds] for m in self.methods()}
        images: dict[str, Path] = {}
        if p.finetune_steps > 0:
            finetune = {m: [self.finetune_dir(m, seed) for seed in p.seeds] for m in self.methods() + ["scratch"]}
            images["Downstream task learning (finetune from each explored world model)"] = plot_curves(
                finetune, out / "finetune.png", title="Task reward during finetuning")
        trajectory = self._r_sem_plot(out / "r_sem_episode.png")
        if trajectory is not None:
            images["Semantic reward r_sem over a SENSEI episode"] = trajectory
        notes = [f"Environment `{self.cfg.env.id}`, annotator `{self.cfg.annotate.annotator}`, "
                 f"{self.cfg.annotate.pairs} pairs, {p.collect_steps} collection steps, {p.explore_steps} "
                 f"exploration steps per run, {p.finetune_steps} finetuning steps, seeds {p.seeds}."]
        pictures, picture_notes = run_pictures(explore, out, {"SENSEI": self.explore_dir("sensei", p.seeds[0])})
        images.update(pictures)
        notes += picture_notes
        report = write_report(explore, out, title=f"SENSEI pipeline: {self.cfg.env.id}", extra_images=images,
                              notes=notes)
        print(f"[pipeline:report] {report}", flush=True)

    def _r_sem_plot(self, out_png: Path) -> Path | None:
        """r_sem over the SENSEI episode (first seed) with the most interactions."""
        from sensei.motif.plot import load_episode, plot_episode  # matplotlib: loaded when the report is written

        run_dir = self.explore_dir("sensei", self.cfg.pipeline.seeds[0])
        episodes = read_jsonl(run_dir / paths.EPISODES_FILE)
        if not episodes:
            return None
        best = max(episodes, key=lambda r: sum(v for k, v in r.items() if k.startswith("interactions/")))
        k = episodes.index(best)
        plot_episode(load_episode(run_dir, int(best["episode"])), out_png,
                     title=f"Semantic reward r_sem over SENSEI's episode {k + 1} of {len(episodes)} "
                           f"({best['length']} steps, ending at env step {best['env_steps']}; the most interactions)")
        return out_png


GEN2_STAGES = ("annotate", "distill", "relabel", "explore")


def pipeline(run_dir: Folder, cfg: Config | None = None) -> PipelineResult:
    """Everything: collect -> annotate -> distill -> explore (SENSEI + ``pipeline.baselines``) ->
    finetune -> report, in the folder ``run_dir``; complete stages are skipped."""
    root = check_call("pipeline", run_dir, cfg)
    return Pipeline(root, cfg if cfg is not None else load_config()).run()


def demo(run_dir: Folder = "runs/demo", cfg: Config | None = None, *, progress: bool = True,
         overrides: Changes | None = None) -> PipelineResult:
    """The `demo` preset's pipeline (SENSEI vs Plan2Explore on MiniGrid DoorKey-5x5, oracle annotator);
    ``cfg``: a config in place of the preset; ``overrides``: changes on top (typed, or ``--set`` texts)."""
    check_call("demo", run_dir, cfg)
    changes = {"run.progress": progress, "annotate.progress": progress, **dict(typed_changes(overrides))}
    cfg = apply_changes(cfg, changes) if cfg is not None else load_config(["demo"], changes)
    start = time.time()
    result = pipeline(run_dir, cfg)
    result.seconds = time.time() - start
    return result


def reannotate(run_dir: Folder, cfg: Config | None = None, *, steps: int, pairs: int = 1000, epochs: int = 10,
               progress: bool = True, overrides: Changes | None = None) -> ReannotateResult:
    """Phase 6 (generation 2, paper: Pokemon Red): label pairs from a SENSEI run's own replay with the
    same annotator and prompt, retrain R_psi on old + new labels, relabel the replay, explore ``steps``
    more. ``cfg``: the run's config (default: the one saved in ``run_dir``); ``overrides``: ``annotate.*``
    changes on top of the first generation's annotator, model and prompt (e.g. ``{"annotate.base_url": ...}``).
    Stages are tracked in ``RUN_DIR/reannotate.json``; re-running resumes."""
    run_dir = check_call("reannotate", run_dir, cfg)
    gen2_labels = label_store_path(run_dir, "gen2")
    extra = section_changes("reannotate", "annotate", overrides)
    if cfg is None and (run_dir / paths.CONFIG_FILE).exists():
        cfg = read_config(run_dir / paths.CONFIG_FILE)
    if cfg is None or not cfg.motif.checkpoint:
        raise SenseiError(f"{run_dir} is not a SENSEI run with a reward model (motif.checkpoint)",
                          fix="run `sensei explore` first")
    state_path = run_dir / paths.REANNOTATE_STATE_FILE
    state = StageTracker.saved_settings(state_path)
    if state is None:
        gen1 = Path(cfg.motif.checkpoint)
        stores = label_stores(gen1)
        counters = RunFolder(run_dir).counters() or {"env_steps": 0}
        state = {"gen1": str(gen1), "old_labels": [st["path"] for st in stores], "annotator": stores[0]["annotator"],
                 # the train view's own model (a two-view job may have asked each view another model)
                 "model": (stores[0].get("models") or {}).get(stores[0]["view"], stores[0]["model"]),
                 "prompt": stores[0]["prompt"], "view": stores[0]["view"],
                 "target_steps": counters["env_steps"] + steps}
    tracker = StageTracker(state_path, state, "pipeline:reannotate", announce_skips=False)
    gen2 = run_dir / paths.MOTIF_GEN2_DIR

    def stage_annotate() -> None:
        settings = {"annotator": state["annotator"], "job": "gen2", "pairs": pairs, "views": [state["view"]],
                    "progress": progress}
        if state["annotator"] != "oracle":
            settings.update(model=state["model"], prompt=state["prompt"])
        annotate(run_dir, overrides={**{f"annotate.{k}": v for k, v in settings.items()}, **extra})

    def stage_distill() -> None:
        labels = [*state["old_labels"], str(gen2_labels)]
        distill(run_dir, labels=labels, out=gen2, progress=progress, epochs=epochs)

    def stage_relabel() -> None:
        from sensei.motif.model import load_reward_model  # torch: loaded when the stage runs
        from sensei.motif.relabel import relabel

        relabel(run_dir, load_reward_model(gen2), **reward_options(cfg), checkpoint=str(gen2.resolve()),
                progress=progress)

    def stage_explore() -> None:
        print(f"[pipeline:reannotate:explore] continuing {run_dir} to step {state['target_steps']} with {gen2}",
              flush=True)
        explore(run_dir, apply_changes(cfg, {"run.progress": progress}), motif=gen2, behavior=cfg.behavior.name,
                steps=state["target_steps"])

    stages = dict(annotate=stage_annotate, distill=stage_distill, relabel=stage_relabel, explore=stage_explore)
    with guard.hold(run_dir), guard.sigterm_as_interrupt():  # the explore stage's trainer shares this lock
        tracker.run([(name, stages[name]) for name in GEN2_STAGES])
    return ReannotateResult(run_dir, gen2)

