"""``sensei train``, ``sensei collect`` and ``sensei config``."""

from __future__ import annotations

import yaml

from pathlib import Path

from sensei.config import (BEHAVIORS, add_config_arguments, all_keys, config_from_args, load_config,
                           read_config, to_dict)
from sensei.errors import SenseiError


def register(sub) -> None:
    """Add the training subcommands."""
    train = sub.add_parser("train", help="train an agent (dreamer, p2e, random, sensei, ...) in a run folder")
    train.add_argument("--behavior", choices=BEHAVIORS, help="what the acting policy maximises (= behavior.name)")
    train.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    add_config_arguments(train)
    train.set_defaults(func=_train)

    explore = sub.add_parser(
        "explore", help="explore with SENSEI (or the motif / fixed ablations) using a distilled R_psi")
    explore.add_argument("--motif", required=True, metavar="CKPT", help="reward model folder from `sensei distill`")
    explore.add_argument("--behavior", choices=("sensei", "motif", "fixed"), default="sensei",
                         help="sensei (Go-Explore switch), motif (beta = 0) or fixed (no switch)")
    explore.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    add_config_arguments(explore)
    explore.set_defaults(func=_explore)

    collect = sub.add_parser(
        "collect", help="collect the initial dataset D_init with Plan2Explore (a p2e run marked as D_init)")
    collect.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    add_config_arguments(collect)
    collect.set_defaults(func=_collect)

    finetune = sub.add_parser(
        "finetune", help="learn a downstream task with DreamerV3 from an explored world model and its replay")
    finetune.add_argument("run_dir", help="the explored run folder (its config, checkpoint and replay are reused)")
    finetune.add_argument("--task", default="reward",
                          help="task reward: 'reward' (the env's) or a name in info['task_rewards']")
    finetune.add_argument("--steps", type=int, required=True, help="environment steps of task learning")
    finetune.add_argument("--out", help="run folder (default RUN_DIR/finetune-TASK[-scratch])")
    finetune.add_argument("--scratch", action="store_true",
                          help="baseline: the same DreamerV3 from scratch (no world model, no replay reused)")
    finetune.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                          help="override a config value (repeatable)")
    finetune.set_defaults(func=_finetune)

    config = sub.add_parser("config", help="print the resolved config, or every valid key")
    config.add_argument("--keys", action="store_true", help="list every valid dotted key")
    add_config_arguments(config)
    config.set_defaults(func=_config)


def _train(args) -> int:
    from sensei.baselines import BASELINES, train_baseline
    from sensei.run import Trainer

    extra = {"behavior.name": args.behavior} if args.behavior else {}
    cfg = config_from_args(args, extra)
    if cfg.behavior.name in BASELINES:  # model-free SB3 baselines run their own loop
        counters = train_baseline(cfg, args.run_dir, kind="train")
    else:
        counters = Trainer(cfg, args.run_dir, kind="train").run()
    print(f"done: {counters['env_steps']} env steps, {counters['updates']} updates -> {args.run_dir}")
    return 0


def _explore(args) -> int:
    from sensei.run import Trainer

    motif = Path(args.motif)
    if not (motif / "metadata.json").exists():
        raise SenseiError(f"{motif} is not a reward model folder (no metadata.json); run `sensei distill` first")
    cfg = config_from_args(args, {"behavior.name": args.behavior, "motif.checkpoint": str(motif.resolve())})
    counters = Trainer(cfg, args.run_dir, kind="explore").run()
    print(f"explored {counters['env_steps']} steps ({counters['episodes']} episodes) -> {args.run_dir}")
    return 0


def _collect(args) -> int:
    from sensei.run import Trainer

    cfg = config_from_args(args, {"behavior.name": "p2e", "run.initial_dataset": True})
    counters = Trainer(cfg, args.run_dir, kind="collect").run()
    print(f"collected {counters['env_steps']} steps ({counters['episodes']} episodes) -> {args.run_dir}")
    return 0


def _config(args) -> int:
    if args.keys:
        print("\n".join(all_keys()))
    else:
        print(yaml.safe_dump(to_dict(config_from_args(args)), sort_keys=False), end="")
    return 0


def finetune_config(source_cfg, task: str, steps: int, scratch: bool, overrides: list[str]):
    """The config of a downstream run: the explored run's env and model, a fresh DreamerV3 task behaviour."""
    changes = {"behavior.name": "dreamer", "behavior.task_policy": False, "behavior.chi": 1.0,
               "run.task": task, "run.steps": steps, "run.initial_dataset": False, "motif.checkpoint": None}
    if not scratch:
        changes["run.prefill"] = 0  # the reused replay and world model replace random prefill
    return load_config("default", [f"{k}={v if v is not None else 'null'}" for k, v in changes.items()] + overrides,
                       base=source_cfg)


def _finetune(args) -> int:
    from sensei.run import Trainer

    source = Path(args.run_dir)
    if not (source / "config.yaml").exists():
        raise SenseiError(f"{source} is not a run folder (no config.yaml); pass the folder of an explore/train run")
    cfg = finetune_config(read_config(source / "config.yaml"), args.task, args.steps, args.scratch, args.overrides)
    out = Path(args.out) if args.out else source / f"finetune-{args.task}{'-scratch' if args.scratch else ''}"
    trainer = (Trainer(cfg, out, kind="finetune-scratch") if args.scratch else
               Trainer(cfg, out, kind="finetune", init_from=source.resolve(), replay_sources=(source.resolve(),)))
    counters = trainer.run()
    print(f"finetuned {args.task} for {counters['env_steps']} steps -> {out}")
    return 0
