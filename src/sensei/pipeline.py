"""The whole SENSEI pipeline in one folder: collect -> annotate -> distill -> explore -> finetune -> report.

Layout of a pipeline folder ``P``::

    P/pipeline.json            the settings and which stages are complete
    P/collect/                 D_init, collected with Plan2Explore (a run folder)
    P/collect/annotations/     the label store(s)
    P/motif/                   R_psi (sensei distill)
    P/explore/<method>-s<seed>/  exploration runs: sensei and the baselines
    P/finetune/<method>-s<seed>/ downstream task learning from each explored world model
                               (and ``scratch-s<seed>``: DreamerV3 from scratch)
    P/report/report.md         the report and its plots

Every stage is one ``sensei`` subcommand, each resumable on its own; a complete stage is
skipped, an interrupted one is re-run and resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from sensei.errors import ConfigError, SenseiError
from sensei.utils import atomic_write_text

STAGES = ("collect", "annotate", "distill", "explore", "finetune", "report")


def run_sensei(stage: str, argv: list[str]) -> None:
    """Run one ``sensei`` subcommand as a pipeline stage; a failure names the command to fix."""
    from sensei.cli import main

    print(f"[pipeline:{stage}] sensei {shlex.join(argv)}", flush=True)
    status = main(argv)
    if status == 130:
        raise KeyboardInterrupt
    if status != 0:
        raise SenseiError(f"pipeline stage {stage!r} failed: sensei {shlex.join(argv)} "
                          "(fix the cause and re-run; finished stages are kept)")


@dataclass
class PipelineSettings:
    """What the pipeline runs; stored in pipeline.json, a resumed pipeline must match it."""

    env: str
    annotator: str = "oracle"
    annotate_args: list[str] = field(default_factory=list)  # extra `sensei annotate` flags
    presets: list[str] = field(default_factory=lambda: ["default"])
    overrides: list[str] = field(default_factory=list)  # --set for every training stage
    collect_steps: int = 5000
    pairs: int = 2000
    distill_epochs: int = 10
    distill_args: list[str] = field(default_factory=list)
    explore_steps: int = 5000
    finetune_steps: int = 2000
    baselines: list[str] = field(default_factory=lambda: ["p2e"])
    seeds: list[int] = field(default_factory=lambda: [0])
    task: str = "reward"
    progress: bool = True


class Pipeline:
    """Runs the stages of :class:`PipelineSettings` in ``root``; :meth:`run` resumes."""

    def __init__(self, root: str | Path, settings: PipelineSettings):
        self.root = Path(root)
        self.settings = settings
        self.state_path = self.root / "pipeline.json"
        self.done: list[str] = []
        if self.state_path.exists():
            saved = json.loads(self.state_path.read_text())
            mine = dataclasses.asdict(settings)
            changed = sorted(k for k in mine if k != "progress" and saved["settings"].get(k) != mine[k])
            if changed:
                raise ConfigError(f"{self.root} is a pipeline with other settings ({', '.join(changed)}); "
                                  "re-run it with the same ones or choose a new --run-dir")
            self.done = list(saved["done"])

    # -- folders ---------------------------------------------------------------------------
    @property
    def collect_dir(self) -> Path:
        return self.root / "collect"

    @property
    def motif_dir(self) -> Path:
        return self.root / "motif"

    def methods(self) -> list[str]:
        """SENSEI first, then the baselines."""
        return ["sensei"] + [b for b in self.settings.baselines if b != "sensei"]

    def explore_dir(self, method: str, seed: int) -> Path:
        return self.root / "explore" / f"{method}-s{seed}"

    def finetune_dir(self, method: str, seed: int) -> Path:
        return self.root / "finetune" / f"{method}-s{seed}"

    # -- running ---------------------------------------------------------------------------
    def _save(self) -> None:
        atomic_write_text(self.state_path, json.dumps(
            {"settings": dataclasses.asdict(self.settings), "done": self.done}, indent=1))

    def _train_flags(self, seed: int) -> list[str]:
        flags = [f"--preset={p}" for p in self.settings.presets]
        flags += ["--env", self.settings.env, "--seed", str(seed)]
        for text in self.settings.overrides + [f"run.progress={str(self.settings.progress).lower()}"]:
            flags += ["--set", text]
        return flags

    def run(self) -> Path:
        """Run every stage not yet complete; returns the report's path."""
        self.root.mkdir(parents=True, exist_ok=True)
        self._save()
        for stage in STAGES:
            if stage in self.done:
                print(f"[pipeline:{stage}] complete, skipped", flush=True)
                continue
            getattr(self, f"_stage_{stage}")()
            self.done.append(stage)
            self._save()
        return self.root / "report" / "report.md"

    def _stage_collect(self) -> None:
        s = self.settings
        run_sensei("collect", ["collect", "--run-dir", str(self.collect_dir), "--steps", str(s.collect_steps),
                                 *self._train_flags(s.seeds[0])])

    def _stage_annotate(self) -> None:
        s = self.settings
        argv = ["annotate", str(self.collect_dir), "--annotator", s.annotator, "--pairs", str(s.pairs),
                *s.annotate_args]
        if not s.progress:
            argv.append("--no-progress")
        run_sensei("annotate", argv)
        from sensei.annotate.store import LabelStore
        from sensei.motif.distill import find_label_stores

        for path in find_label_stores(self.collect_dir):
            store = LabelStore(path)
            try:
                pending = store.counts()["pending"]
            finally:
                store.close()
            if pending:
                raise SenseiError(f"{pending} pairs of {path} are still unlabelled (requests failed); "
                                  "re-run the pipeline to retry them")

    def _stage_distill(self) -> None:
        s = self.settings
        argv = ["distill", str(self.collect_dir), "--out", str(self.motif_dir),
                "--epochs", str(s.distill_epochs), *s.distill_args]
        if not s.progress:
            argv.append("--no-progress")
        run_sensei("distill", argv)

    def _stage_explore(self) -> None:
        s = self.settings
        for seed in s.seeds:
            for method in self.methods():
                run_dir = str(self.explore_dir(method, seed))
                if method in ("sensei", "motif", "fixed"):
                    argv = ["explore", "--behavior", method, "--motif", str(self.motif_dir)]
                else:
                    argv = ["train", "--behavior", method]
                argv += ["--run-dir", run_dir, "--steps", str(s.explore_steps), *self._train_flags(seed)]
                run_sensei("explore", argv)

    def _stage_finetune(self) -> None:
        s = self.settings
        if s.finetune_steps <= 0:
            return
        common = ["--task", s.task, "--steps", str(s.finetune_steps), "--set",
                  f"run.progress={str(s.progress).lower()}"]
        for seed in s.seeds:
            for method in self.methods():
                run_sensei("finetune", ["finetune", str(self.explore_dir(method, seed)), *common,
                                          "--out", str(self.finetune_dir(method, seed))])
            run_sensei("finetune", ["finetune", str(self.explore_dir("sensei", seed)), *common, "--scratch",
                                      "--out", str(self.finetune_dir("scratch", seed))])

    def _stage_report(self) -> None:
        from sensei.report.markdown import write_report
        from sensei.report.plots import plot_curves

        s = self.settings
        out = self.root / "report"
        explore = {m: [self.explore_dir(m, seed) for seed in s.seeds] for m in self.methods()}
        images: dict[str, Path] = {}
        if s.finetune_steps > 0:
            finetune = {m: [self.finetune_dir(m, seed) for seed in s.seeds] for m in self.methods() + ["scratch"]}
            images["Downstream task learning (finetune from each explored world model)"] = plot_curves(
                finetune, out / "finetune.png", title="Task reward during finetuning")
        trajectory = self._r_sem_plot(out / "r_sem_episode.png")
        if trajectory is not None:
            images["Semantic reward r_sem over a SENSEI episode"] = trajectory
        notes = [f"Environment `{s.env}`, annotator `{s.annotator}`, {s.pairs} pairs, "
                 f"{s.collect_steps} collection steps, {s.explore_steps} exploration steps per run, "
                 f"{s.finetune_steps} finetuning steps, seeds {s.seeds}."]
        from sensei.report.pictures import run_pictures

        pictures, picture_notes = run_pictures(explore, out, {"SENSEI": self.explore_dir("sensei", s.seeds[0])})
        images.update(pictures)
        notes += picture_notes
        report = write_report(explore, out, title=f"SENSEI pipeline: {s.env}", extra_images=images, notes=notes)
        print(f"[pipeline:report] {report}", flush=True)

    def _r_sem_plot(self, out_png: Path) -> Path | None:
        """r_sem over the SENSEI episode (first seed) with the most interactions."""
        from sensei.motif.plot import load_episode, plot_episode
        from sensei.utils import read_jsonl

        run_dir = self.explore_dir("sensei", self.settings.seeds[0])
        episodes = read_jsonl(run_dir / "episodes.jsonl")
        if not episodes:
            return None
        best = max(episodes, key=lambda r: sum(v for k, v in r.items() if k.startswith("interactions/")))
        plot_episode(load_episode(run_dir, int(best["episode"])), out_png)
        return out_png


# The embedded default main job: SENSEI vs Plan2Explore on a small MiniGrid task with the oracle
# annotator, sized for a 2-core CPU (see README, "sensei demo").
DEMO = PipelineSettings(
    env="minigrid:DoorKey-5x5",
    annotator="oracle",
    presets=["tiny"],
    overrides=["agent.batch_size=8", "agent.batch_length=32", "agent.train_ratio=16", "env.max_steps=100",
               "run.prefill=500", "run.log_every=500", "run.checkpoint_every=1000", "agent.threads=2",
               "replay.frame_every=1"],
    collect_steps=3000,
    pairs=1500,
    distill_epochs=8,
    explore_steps=4000,
    finetune_steps=1500,
    baselines=["p2e"],
    seeds=[0],
)


GEN2_STAGES = ("annotate", "distill", "relabel", "explore")


def reannotate(run_dir: str | Path, steps: int, pairs: int, annotate_args: list[str] | None = None,
               epochs: int = 10, progress: bool = True) -> Path:
    """Generation 2 (paper, Pokemon Red): label pairs from a SENSEI run's own replay with the same
    annotator and prompt, retrain R_psi on old + new labels, relabel the replay, explore ``steps`` more.

    Stages are tracked in ``RUN_DIR/reannotate.json``; re-running resumes. Returns the new R_psi folder.
    """
    from sensei.config import read_config
    from sensei.run import read_checkpoint_counters

    run_dir = Path(run_dir)
    cfg = read_config(run_dir / "config.yaml") if (run_dir / "config.yaml").exists() else None
    if cfg is None or not cfg.motif.checkpoint:
        raise SenseiError(f"{run_dir} is not a SENSEI run with a reward model (motif.checkpoint); "
                          "run `sensei explore` first")
    state_path = run_dir / "reannotate.json"
    if state_path.exists():
        state = json.loads(state_path.read_text())
    else:
        gen1 = Path(cfg.motif.checkpoint)
        stores = json.loads((gen1 / "metadata.json").read_text())["label_source"]["stores"]
        counters = read_checkpoint_counters(run_dir) or {"env_steps": 0}
        state = {"gen1": str(gen1), "old_labels": [st["path"] for st in stores], "annotator": stores[0]["annotator"],
                 "model": stores[0]["model"], "prompt": stores[0]["prompt"], "view": stores[0]["view"],
                 "target_steps": counters["env_steps"] + steps, "done": []}
    gen2 = run_dir / "motif-gen2"

    def save() -> None:
        atomic_write_text(state_path, json.dumps(state, indent=1))

    save()
    no_progress = [] if progress else ["--no-progress"]
    for stage in GEN2_STAGES:
        if stage in state["done"]:
            continue
        if stage == "annotate":
            argv = ["annotate", str(run_dir), "--annotator", state["annotator"], "--job", "gen2",
                    "--pairs", str(pairs), "--views", state["view"], *no_progress]
            if state["annotator"] != "oracle":
                argv += ["--model", state["model"], "--prompt", state["prompt"]]
            run_sensei("reannotate:annotate", argv + list(annotate_args or []))
        elif stage == "distill":
            from sensei.annotate.store import job_path

            labels = [*state["old_labels"], str(job_path(run_dir, "gen2"))]
            run_sensei("reannotate:distill", ["distill", str(run_dir), "--out", str(gen2), "--epochs", str(epochs),
                                              *no_progress, *[arg for path in labels for arg in ("--labels", path)]])
        elif stage == "relabel":
            run_sensei("reannotate:relabel", ["relabel", str(run_dir), "--motif", str(gen2), *no_progress])
        else:
            from sensei.run import Trainer

            cfg.motif.checkpoint, cfg.run.steps, cfg.run.progress = str(gen2.resolve()), state["target_steps"], progress
            print(f"[pipeline:reannotate:explore] continuing {run_dir} to step {cfg.run.steps} with {gen2}", flush=True)
            Trainer(cfg, run_dir, kind="explore").run()
        state["done"].append(stage)
        save()
    return gen2


def register(sub) -> None:
    """Add ``sensei pipeline``, ``sensei demo`` and ``sensei reannotate``."""
    r = sub.add_parser("reannotate", help="generation 2: annotate a SENSEI run's own data, retrain R_psi on "
                                          "old + new labels, relabel, continue exploring")
    r.add_argument("run_dir", help="a SENSEI exploration run folder")
    r.add_argument("--steps", type=int, required=True, help="further exploration steps with the new R_psi")
    r.add_argument("--pairs", type=int, default=1000, help="new pairs to annotate")
    r.add_argument("--epochs", type=int, default=10, help="R_psi training epochs")
    r.add_argument("--annotate-args", default="", help="extra `sensei annotate` flags as one string "
                                                       "(e.g. \"--base-url URL\" for an openai endpoint)")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=_reannotate)

    p = sub.add_parser("pipeline", help="collect -> annotate -> distill -> explore -> finetune -> report, resumable")
    p.add_argument("--env", required=True, help="environment id")
    p.add_argument("--run-dir", required=True, help="pipeline folder; re-running on it resumes")
    p.add_argument("--annotator", choices=("oracle", "openai", "transformers"), default="oracle")
    p.add_argument("--annotate-args", default="",
                   help="extra `sensei annotate` flags as one string, e.g. \"--model gpt-4o --base-url URL\"")
    p.add_argument("--preset", action="append", default=None, help="config preset(s) for every training stage")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for every training stage (repeatable)")
    p.add_argument("--collect-steps", type=int, default=PipelineSettings.collect_steps)
    p.add_argument("--pairs", type=int, default=PipelineSettings.pairs)
    p.add_argument("--distill-epochs", type=int, default=PipelineSettings.distill_epochs)
    p.add_argument("--explore-steps", type=int, default=PipelineSettings.explore_steps)
    p.add_argument("--finetune-steps", type=int, default=PipelineSettings.finetune_steps,
                   help="0 skips finetuning")
    p.add_argument("--baselines", default="p2e", help="comma-separated behaviours beside sensei (e.g. p2e,motif)")
    p.add_argument("--seeds", default="0", help="comma-separated seeds of the exploration runs")
    p.add_argument("--task", default="reward", help="downstream task for finetuning")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_pipeline)

    d = sub.add_parser("demo", help="the whole pipeline on MiniGrid DoorKey-5x5 with the oracle, SENSEI vs "
                                    "Plan2Explore, sized for a laptop CPU (about 12 minutes on 2 cores)")
    d.add_argument("--run-dir", default="runs/demo", help="pipeline folder (default runs/demo); re-run resumes")
    d.add_argument("--no-progress", action="store_true")
    d.set_defaults(func=_demo)


def _csv(text: str, kind=str) -> list:
    return [kind(x.strip()) for x in text.split(",") if x.strip()]


def _pipeline(args) -> int:
    settings = PipelineSettings(
        env=args.env, annotator=args.annotator, annotate_args=shlex.split(args.annotate_args),
        presets=args.preset or ["default"], overrides=list(args.overrides), collect_steps=args.collect_steps,
        pairs=args.pairs, distill_epochs=args.distill_epochs, explore_steps=args.explore_steps,
        finetune_steps=args.finetune_steps, baselines=_csv(args.baselines), seeds=_csv(args.seeds, int),
        task=args.task, progress=not args.no_progress)
    report = Pipeline(args.run_dir, settings).run()
    print(f"report: {report}")
    return 0


def _demo(args) -> int:
    import time

    settings = dataclasses.replace(DEMO, progress=not args.no_progress)
    start = time.time()
    report = Pipeline(args.run_dir, settings).run()
    print(f"demo finished in {(time.time() - start) / 60:.1f} min; report: {report}")
    return 0


def _reannotate(args) -> int:
    gen2 = reannotate(args.run_dir, args.steps, args.pairs, shlex.split(args.annotate_args), args.epochs,
                      progress=not args.no_progress)
    print(f"generation 2 reward model: {gen2}; exploration continued in {args.run_dir}")
    return 0
