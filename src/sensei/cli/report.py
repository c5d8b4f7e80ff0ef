"""``sensei report`` (a run's markdown report with its pictures) and ``sensei eval`` (videos + returns)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sensei import paths
from sensei.errors import SenseiError


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``report`` and ``eval``."""
    p = sub.add_parser("report", help="markdown report of run folder(s): interactions, curves, open-loop "
                                      "world-model predictions, coverage maps",
                       description="Write a markdown report of one or several run folders (FIRST_RUN/report/"
                                   "report.md): what each run is (env steps, updates, model size, behaviour), "
                                   "interaction counts, reward curves, the world model's open-loop predictions "
                                   "and, for grid envs, coverage maps. Reads only what the checkpoints count.")
    p.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN", help="run folder(s); several are compared")
    p.add_argument("--out", type=Path, help="output folder (default FIRST_RUN/report)")
    p.add_argument("--sequences", type=int, default=4, help="open-loop sequences per run (default 4)")
    p.set_defaults(func=_report)

    e = sub.add_parser("eval", help="run a run's saved policy: returns and interaction counts as JSON, "
                                    "optionally videos with r_sem, r_dis and the task reward under the frames",
                       description="Play episodes with a run's saved policy (its latest checkpoint) and write "
                                   "RUN/eval/POLICY/eval.json: returns, lengths and interaction counts; with "
                                   "--video one MP4 per episode. From Python: sensei.load_policy(RUN).")
    e.add_argument("run_dir", type=Path, metavar="RUN", help="a train/explore/finetune run folder")
    e.add_argument("--episodes", type=int, default=1, help="episodes to play (default 1)")
    e.add_argument("--policy", choices=("task", "explore"), default="task",
                   help="task: the task policy's mode (the exploration policy's where none is trained); "
                        "explore: the exploration policy, sampled")
    e.add_argument("--video", action="store_true", help="write episode_<k>.mp4 (.gif without imageio-ffmpeg)")
    e.add_argument("--out", type=Path, help="output folder (default RUN/eval/POLICY)")
    e.add_argument("--seed", type=int, default=None, help="seed of the first episode (then +1 per episode)")
    e.set_defaults(func=_eval)


def _report(args) -> int:
    from sensei.report.markdown import write_report  # lazy for start-up time (numpy)
    from sensei.report.pictures import run_pictures

    for run_dir in args.run_dirs:
        if not (run_dir / paths.CONFIG_FILE).exists():
            raise SenseiError(f"{run_dir} is not a run folder (no config.yaml)")
    out = args.out or args.run_dirs[0] / paths.REPORT_DIR
    runs = {run_dir.name: [run_dir] for run_dir in args.run_dirs}
    images, notes = run_pictures(runs, out, {run_dir.name: run_dir for run_dir in args.run_dirs}, args.sequences)
    report = write_report(runs, out, title=f"sensei report: {', '.join(runs)}", extra_images=images, notes=notes)
    print(f"report: {report}")
    return 0


def _eval(args) -> int:
    from sensei.eval import evaluate  # lazy for start-up time (torch)

    summary = evaluate(args.run_dir, episodes=args.episodes, policy=args.policy, video=args.video,
                       out_dir=args.out, seed=args.seed)
    out = args.out or args.run_dir / paths.EVAL_DIR / args.policy
    print(json.dumps({k: summary[k] for k in ("return_mean", "return_std", "length_mean", "interactions_mean")}))
    print(f"wrote {out / paths.EVAL_FILE}" + (f" and {args.episodes} video(s)" if args.video else ""))
    return 0
