"""Subcommands ``distill``, ``relabel`` and ``plot-reward``."""

from __future__ import annotations

import argparse
from pathlib import Path

from sensei.cli.args import add_config_arguments, config_from_args
from sensei.config import read_config
from sensei.config.variants import reward_options
from sensei.errors import SenseiError
from sensei.paths import CONFIG_FILE, MOTIF_DIR, PLOTS_DIR


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the motif subcommands to the ``sensei`` parser."""
    p = subparsers.add_parser(
        "distill", help="train the semantic reward R_psi (VLM-Motif) on a label store",
        description="Train R_psi on annotated pairs; resumable (re-run the same command). "
                    "Settings are the distill.* config keys (`sensei config --keys`), e.g. --set distill.lr=3e-5 "
                    "--set distill.grid_lr=[1e-4,1e-5]; with --grid the grid_* lists replace batch_size, lr, "
                    "weight_decay and channels_max.")
    p.add_argument("run_dir", type=Path, help="run folder whose replay the labelled pairs come from")
    p.add_argument("--labels", type=Path, action="append", metavar="DB",
                   help="label store (repeat to train on several, e.g. generation 1 + 2); "
                        "default: the one under RUN_DIR/annotations/")
    p.add_argument("--out", type=Path, help="output folder (default RUN_DIR/motif)")
    p.add_argument("--epochs", type=int, help="training epochs (default 50)")
    p.add_argument("--grid", action="store_true", help="grid search over batch size, lr, weight decay, width")
    p.add_argument("--workers", type=int, default=1, help="grid trials run in parallel (default 1: sequential)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_arguments(p, env=False, steps=False, seed=False)
    p.set_defaults(func=_distill)

    p = subparsers.add_parser("relabel", help="write r_sem of a reward model into every step of a replay",
                              description="Score every stored step of RUN_DIR's replay with a reward model and "
                                          "write it as the steps' r_sem (e.g. after distilling a new R_psi). "
                                          "Resumable: chunks done by the same model are skipped.")
    p.add_argument("run_dir", type=Path, help="run folder whose replay is relabelled")
    p.add_argument("--motif", type=Path, required=True, metavar="CKPT", help="checkpoint folder from `sensei distill`")
    p.add_argument("--raw", action="store_true", default=None,
                   help="store raw R_psi outputs (default: the run's motif.normalize, else standardised)")
    p.add_argument("--clip", type=float, help="clip r_sem to +-CLIP (default: the run's motif.clip, else none)")
    p.add_argument("--batch-size", type=int, default=256, help="frames scored per forward pass (default 256)")
    p.add_argument("--device", default="cpu", help="where R_psi runs: cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--limit", type=int, help="relabel at most this many chunks in this call")
    p.add_argument("--allow-env-mismatch", action="store_true",
                   help="use a reward model distilled on another env than the run's")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_relabel)

    p = subparsers.add_parser("plot-reward", help="plot r_sem over an episode with a strip of frames (PNG)",
                              description="Plot r_sem over one stored episode of RUN_DIR (the stored values, or "
                                          "a reward model's scores with --motif) with the frames at its peaks "
                                          "(or at --steps) under the curve.")
    p.add_argument("run_dir", type=Path, help="run folder whose replay holds the episode")
    p.add_argument("--episode", type=int, default=0, metavar="K", help="K-th episode of the replay (0-based)")
    p.add_argument("--motif", type=Path, metavar="CKPT", help="score with this checkpoint (default: stored r_sem)")
    p.add_argument("--steps", help="comma-separated steps to show as frames (default: peaks of r_sem)")
    p.add_argument("--frames", type=int, default=6, help="number of frames when --steps is not given")
    p.add_argument("--view", help="annotation frame to show (default: the checkpoint's train_view, else main)")
    p.add_argument("--out", type=Path, help="PNG path (default RUN_DIR/plots/r_sem_episode<K>.png)")
    p.set_defaults(func=_plot)


def _distill(args: argparse.Namespace) -> int:
    from sensei.phases import distill  # lazy for start-up time (numpy)

    cfg = config_from_args(args, flags={"epochs": "distill.epochs"})
    result = distill(args.run_dir, cfg, labels=args.labels, out=args.out, grid=args.grid, workers=args.workers,
                     progress=not args.no_progress)
    print(f"R_psi: best epoch {result.best_epoch}, val loss {result.val_loss:.4f}, "
          f"val accuracy {result.val_accuracy:.3f} -> {args.out or args.run_dir / MOTIF_DIR}")
    return 0


def _relabel(args: argparse.Namespace) -> int:
    from sensei.motif.model import load_reward_model  # lazy for start-up time (torch)
    from sensei.motif.relabel import relabel

    model = load_reward_model(args.motif, device=args.device)
    normalize, clip, center = True, None, False
    if (args.run_dir / CONFIG_FILE).exists():  # score as the run's exploration did
        options = reward_options(read_config(args.run_dir / CONFIG_FILE))
        normalize, clip, center = options["normalize"], options["clip"], options["center"]
    if args.raw is not None:
        normalize, center = not args.raw, False if args.raw else center
    clip = clip if args.clip is None else args.clip
    report = relabel(args.run_dir, model, normalize=normalize, clip=clip, center=center, batch_size=args.batch_size,
                     limit=args.limit, checkpoint=str(args.motif.resolve()), progress=not args.no_progress,
                     allow_env_mismatch=args.allow_env_mismatch)
    print(f"relabelled {report.relabelled} chunks ({report.already_done} already done by this model, "
          f"{report.remaining} left; {report.from_frames} steps from kept frames, "
          f"{report.from_image} from the agent image)")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from sensei.data.reader import episode_ids  # lazy for start-up time (numpy, torch)
    from sensei.motif.model import load_reward_model
    from sensei.motif.plot import load_episode, plot_episode

    ids = episode_ids(args.run_dir)
    if not 0 <= args.episode < len(ids):
        raise SenseiError(f"--episode {args.episode}: the replay of {args.run_dir} has {len(ids)} episodes")
    model = load_reward_model(args.motif) if args.motif else None
    view = args.view or (str(model.metadata.get("train_view") or "main") if model else "main")
    episode = load_episode(args.run_dir, ids[args.episode], model, view=view)
    try:
        steps = [int(s) for s in args.steps.split(",")] if args.steps else None
    except ValueError:
        raise SenseiError(f"--steps {args.steps!r} must be comma-separated integers, e.g. 0,12,40") from None
    out = args.out or args.run_dir / PLOTS_DIR / f"r_sem_episode{args.episode}.png"
    plot_episode(episode, out, steps=steps, n_frames=args.frames,
                 title=f"Semantic reward r_sem, episode {args.episode} of {args.run_dir.name}")
    print(f"wrote {out}")
    return 0
