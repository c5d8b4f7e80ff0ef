"""``sensei train``, ``sensei collect`` and ``sensei config``."""

from __future__ import annotations

import argparse

from sensei.cli.args import add_config_arguments, config_from_args
from sensei.config import keys_help, to_dict
from sensei.config.behaviors import BEHAVIORS, SEMANTIC_BEHAVIORS
from sensei.errors import did_you_mean


def _behavior(semantic: bool = False):
    """An argparse ``type`` checking a behaviour name against the behaviour table."""

    def check(name: str) -> str:
        known = SEMANTIC_BEHAVIORS if semantic else BEHAVIORS
        if name not in known:
            raise argparse.ArgumentTypeError(f"unknown behaviour {name!r}{did_you_mean(name, known)} "
                                             f"(known: {', '.join(known)})")
        return name

    check.__name__ = "behaviour"
    return check


def register(sub) -> None:
    """Add the training subcommands."""
    train = sub.add_parser(
        "train", help="train an agent (dreamer, p2e, random, sensei, ...) in a run folder",
        description="Train one agent in a run folder: DreamerV3 on the task reward (dreamer), Plan2Explore "
                    "(p2e), random actions, the model-free baselines (ppo, rnd) or, with motif.checkpoint, "
                    "SENSEI. Re-running the same command on the same folder resumes from its checkpoint.")
    train.add_argument("--behavior", type=_behavior(), metavar="NAME",
                       help="what the acting policy maximises (= behavior.name): random, dreamer, p2e, motif, "
                            "fixed, sensei, ppo or rnd")
    train.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    add_config_arguments(train)
    train.set_defaults(func=_train)

    explore = sub.add_parser(
        "explore", help="explore with SENSEI (or the motif / fixed ablations) using a distilled R_psi",
        description="Explore with a distilled semantic reward R_psi (from `sensei distill`): SENSEI's "
                    "Go-Explore switch between r_sem and Plan2Explore's r_dis, or its ablations. Resumable.")
    explore.add_argument("--motif", required=True, metavar="CKPT", help="reward model folder from `sensei distill`")
    explore.add_argument("--behavior", type=_behavior(semantic=True), default="sensei", metavar="NAME",
                         help="sensei (Go-Explore switch), motif (beta = 0) or fixed (no switch)")
    explore.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    explore.add_argument("--allow-env-mismatch", action="store_true",
                         help="use a reward model distilled on another env (= motif.allow_env_mismatch)")
    add_config_arguments(explore)
    explore.set_defaults(func=_explore)

    collect = sub.add_parser(
        "collect", help="collect the initial dataset D_init with Plan2Explore (a p2e run marked as D_init)",
        description="Collect the initial dataset D_init for annotation: a Plan2Explore run whose run.json "
                    "marks its replay as D_init. Resumable; more --steps extend it.")
    collect.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    add_config_arguments(collect)
    collect.set_defaults(func=_collect)

    finetune = sub.add_parser(
        "finetune", help="learn a downstream task with DreamerV3 from an explored world model and its replay",
        description="Learn a downstream task with DreamerV3, starting from an explored run's world model and "
                    "sampling its replay too (or from scratch with --scratch, the baseline). Resumable.")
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

    config = sub.add_parser(
        "config", help="print the resolved config, or every valid key",
        description="Print the config that --preset/--set/--env/... resolve to, as YAML (what a run folder's "
                    "config.yaml would hold), or with --keys every valid dotted key with its default and help.")
    config.add_argument("--keys", action="store_true", help="list every valid dotted key with its default and help")
    add_config_arguments(config)
    config.set_defaults(func=_config)


def _train(args) -> int:
    from sensei.phases import train  # lazy for start-up time (numpy)

    result = train(args.run_dir, config_from_args(args), behavior=args.behavior)
    print(f"done: {result.env_steps} env steps, {result.updates} updates -> {result.run_dir}")
    return 0


def _explore(args) -> int:
    from sensei.phases import explore  # lazy for start-up time (numpy)

    extra = {"motif.allow_env_mismatch": True} if args.allow_env_mismatch else None
    result = explore(args.run_dir, config_from_args(args, extra), motif=args.motif, behavior=args.behavior)
    print(f"explored {result.env_steps} steps ({result.episodes} episodes) -> {result.run_dir}")
    return 0


def _collect(args) -> int:
    from sensei.phases import collect  # lazy for start-up time (numpy)

    result = collect(args.run_dir, config_from_args(args))
    print(f"collected {result.env_steps} steps ({result.episodes} episodes) -> {result.run_dir}")
    return 0


def _config(args) -> int:
    import yaml  # lazy for start-up time

    if args.keys:
        for key, default, text in keys_help():
            shown = yaml.safe_dump(default, default_flow_style=True).strip().removesuffix("...").strip()
            print(f"{key} = {shown}" + (f"    # {text}" if text else ""))
    else:
        print(yaml.safe_dump(to_dict(config_from_args(args)), sort_keys=False), end="")
    return 0


def _finetune(args) -> int:
    from sensei.phases import finetune  # lazy for start-up time (numpy)

    result = finetune(args.run_dir, steps=args.steps, task=args.task, scratch=args.scratch, out=args.out,
                      overrides=args.overrides)
    print(f"finetuned {args.task} for {result.env_steps} steps -> {result.run_dir}")
    return 0
