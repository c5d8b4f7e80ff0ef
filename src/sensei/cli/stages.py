"""``sensei pipeline``, ``sensei demo`` and ``sensei reannotate``: thin layers over :mod:`sensei.stages`."""

from __future__ import annotations

from sensei.cli.args import add_config_arguments, config_from_args
from sensei.config import parse_override
from sensei.errors import ConfigError

# The pipeline command's own defaults (a short CPU-sized run with the oracle), below presets and flags.
PIPELINE_DEFAULTS = {"annotate.annotator": "oracle", "annotate.pairs": 2000, "distill.epochs": 10}
# argparse dest -> config key, for the flags that are config shortcuts.
PIPELINE_FLAGS = {"annotator": "annotate.annotator", "pairs": "annotate.pairs", "distill_epochs": "distill.epochs",
                  "collect_steps": "pipeline.collect_steps", "explore_steps": "pipeline.explore_steps",
                  "finetune_steps": "pipeline.finetune_steps", "task": "pipeline.task"}


def register(sub) -> None:
    """Add ``sensei pipeline``, ``sensei demo`` and ``sensei reannotate``."""
    r = sub.add_parser("reannotate", help="generation 2: annotate a SENSEI run's own data, retrain R_psi on "
                                          "old + new labels, relabel, continue exploring",
                       description="SENSEI's generation 2: label pairs of an exploration run's own replay, "
                                   "distill R_psi again on the old and the new labels, relabel the replay and "
                                   "explore --steps further with the new reward model. Resumable.")
    r.add_argument("run_dir", help="a SENSEI exploration run folder")
    r.add_argument("--steps", type=int, required=True, help="further exploration steps with the new R_psi")
    r.add_argument("--pairs", type=int, default=1000, help="new pairs to annotate")
    r.add_argument("--epochs", type=int, default=10, help="R_psi training epochs")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="annotate.KEY=VALUE",
                   help="annotation setting for the new labels, e.g. --set annotate.base_url=URL (repeatable)")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.set_defaults(func=_reannotate)

    p = sub.add_parser("pipeline", help="collect -> annotate -> distill -> explore -> finetune -> report, resumable",
                       description="The whole method in one folder: collect D_init with Plan2Explore, annotate "
                                   "pairs, distill R_psi, explore with SENSEI and the baselines, finetune a task "
                                   "from each explored world model (and from scratch), write the report. Every "
                                   "stage resumes; larger --*-steps on a finished folder extend it.")
    p.add_argument("--run-dir", required=True, help="pipeline folder; re-running on it resumes")
    p.add_argument("--annotator", choices=("oracle", "openai", "transformers"),
                   help="who labels the pairs (default oracle; = annotate.annotator; other annotation "
                        "settings: --set annotate.model=gpt-4o --set annotate.base_url=URL ...)")
    p.add_argument("--collect-steps", type=int, help="= pipeline.collect_steps")
    p.add_argument("--pairs", type=int, help="= annotate.pairs (default 2000)")
    p.add_argument("--distill-epochs", type=int, help="= distill.epochs (default 10)")
    p.add_argument("--explore-steps", type=int, help="= pipeline.explore_steps")
    p.add_argument("--finetune-steps", type=int, help="= pipeline.finetune_steps; 0 skips finetuning")
    p.add_argument("--baselines",
                   help="comma-separated behaviours beside sensei, e.g. p2e,motif (= pipeline.baselines)")
    p.add_argument("--seeds", help="comma-separated seeds of the exploration runs (= pipeline.seeds)")
    p.add_argument("--task", help="downstream task for finetuning (= pipeline.task)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config_arguments(p, steps=False, seed=False)
    p.set_defaults(func=_pipeline)

    d = sub.add_parser("demo", help="the whole pipeline on MiniGrid DoorKey-5x5 with the oracle, SENSEI vs "
                                    "Plan2Explore, sized for a laptop CPU (about 17 minutes on 2 cores); "
                                    "= sensei pipeline --preset demo --run-dir runs/demo",
                       description="The whole pipeline at laptop size: on minigrid:DoorKey-5x5, collect D_init, "
                                   "label 1500 pairs with the privileged oracle, distill R_psi, explore with "
                                   "SENSEI and Plan2Explore, finetune a task from each world model (and from "
                                   "scratch) and write RUN_DIR/report/report.md; about 17 minutes on 2 CPU "
                                   "cores. Interrupt it and run it again: it resumes. = sensei pipeline "
                                   "--preset demo --run-dir runs/demo.")
    d.add_argument("--run-dir", default="runs/demo", help="pipeline folder (default runs/demo); re-run resumes")
    d.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a value of the demo preset, e.g. --set agent.threads=4 (repeatable; "
                        "`sensei config --keys` lists every key)")
    d.add_argument("--no-progress", action="store_true", help="no progress bars")
    d.set_defaults(func=_demo)


def _csv(text: str | None, kind=str) -> list | None:
    return None if text is None else [kind(x.strip()) for x in text.split(",") if x.strip()]


def _progress_overrides(args) -> dict:
    return {"run.progress": False, "annotate.progress": False} if args.no_progress else {}


def _pipeline(args) -> int:
    from sensei.stages import pipeline  # lazy for start-up time (numpy)

    extra = _progress_overrides(args)
    for key, value in (("pipeline.baselines", _csv(args.baselines)), ("pipeline.seeds", _csv(args.seeds, int))):
        if value is not None:
            extra[key] = value
    cfg = config_from_args(args, extra, flags=PIPELINE_FLAGS, defaults=PIPELINE_DEFAULTS)
    print(f"report: {pipeline(args.run_dir, cfg).report}")
    return 0


def _demo(args) -> int:
    from sensei.stages import demo  # lazy for start-up time (numpy)

    result = demo(args.run_dir, progress=not args.no_progress, overrides=args.overrides)
    print(f"demo finished in {result.seconds / 60:.1f} min; report: {result.report}")
    return 0


def _reannotate(args) -> int:
    from sensei.stages import reannotate  # lazy for start-up time (numpy)

    overrides = dict(parse_override(text) for text in args.overrides)
    for key in overrides:
        if not key.startswith("annotate."):
            raise ConfigError(f"reannotate --set takes annotate.* keys only, got {key!r}")
    result = reannotate(args.run_dir, steps=args.steps, pairs=args.pairs, epochs=args.epochs,
                        progress=not args.no_progress, overrides=overrides)
    print(f"generation 2 reward model: {result.motif_dir}; exploration continued in {result.run_dir}")
    return 0
