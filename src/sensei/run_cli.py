"""``sensei train``, ``sensei collect`` and ``sensei config``."""

from __future__ import annotations

import yaml

from sensei.config import BEHAVIORS, add_config_arguments, all_keys, config_from_args, to_dict


def register(sub) -> None:
    """Add the training subcommands."""
    train = sub.add_parser("train", help="train an agent (dreamer, p2e, random, sensei, ...) in a run folder")
    train.add_argument("--behavior", choices=BEHAVIORS, help="what the acting policy maximises (= behavior.name)")
    train.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    add_config_arguments(train)
    train.set_defaults(func=_train)

    collect = sub.add_parser(
        "collect", help="collect the initial dataset D_init with Plan2Explore (a p2e run marked as D_init)")
    collect.add_argument("--run-dir", required=True, help="run folder; re-running on it resumes")
    add_config_arguments(collect)
    collect.set_defaults(func=_collect)

    config = sub.add_parser("config", help="print the resolved config, or every valid key")
    config.add_argument("--keys", action="store_true", help="list every valid dotted key")
    add_config_arguments(config)
    config.set_defaults(func=_config)


def _train(args) -> int:
    from sensei.run import Trainer

    extra = {"behavior.name": args.behavior} if args.behavior else {}
    cfg = config_from_args(args, extra)
    counters = Trainer(cfg, args.run_dir, kind="train").run()
    print(f"done: {counters['env_steps']} env steps, {counters['updates']} updates -> {args.run_dir}")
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
