"""``sensei envs`` (list the env ids) and ``sensei env-check ENV`` (random steps, contract, speed)."""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

from sensei.errors import EnvError, SenseiError
from sensei.progress import ProgressBar

# gymnasium, numpy, rich and the env families are imported by the commands, not at parser build time.

# How many evenly spaced steps ``env-check --out`` saves, besides each interaction's first step.
SAMPLED_FRAMES = 5


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``envs`` and ``env-check`` subcommands."""
    envs = subparsers.add_parser("envs", help="list the environment ids of every family",
                                 description="List the environment ids of every family with "
                                             "their observation and action spaces.")
    envs.set_defaults(func=show_envs)

    check = subparsers.add_parser(
        "env-check", help="step an env randomly: contract, interactions, steps/s",
        description="Take random steps in ENV, check the env contract on every step, count "
                    "the interactions and measure steps/s; optionally save frames as PNG.")
    check.add_argument("env", metavar="ENV", help="env id, e.g. minigrid:DoorKey-5x5 (see `sensei envs`)")
    check.add_argument("--steps", type=int, default=500, help="random steps to take (default 500)")
    check.add_argument("--out", type=Path, default=None,
                       help="folder for PNGs of agent images and annotation frames (default: none)")
    check.add_argument("--seed", type=int, default=0, help="seed of the env and the actions")
    check.add_argument("--obs", choices=("pixels", "symbolic"), default="pixels",
                       help="observations to check: pixels, or symbolic (also obs['cells']; MiniGrid, MiniHack)")
    check.set_defaults(func=env_check)


def describe_space(space) -> str:
    """A short human-readable form of an action or observation space."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return f"Discrete({space.n})"
    if isinstance(space, gym.spaces.Box):
        return f"Box({'x'.join(map(str, space.shape))})"
    return type(space).__name__


def show_envs(args: argparse.Namespace) -> int:
    """Print a table per env family, building each listed env once to read its spaces."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from sensei.envs.base import list_envs, make_env  # lazy for start-up time (numpy, gymnasium)

    console = Console()
    console.print("Every env gives a 64x64x3 uint8 'image'; try one with `sensei env-check ID`.")
    for info in list_envs():
        title = f"[bold]{escape(info.family)}[/bold]: {escape(info.description)}"
        if not info.available:
            ids = f"\n  ids: {escape(', '.join(info.ids))}" if info.ids else ""
            console.print(f"{title}{ids}\n  missing: {escape('; '.join(info.missing))}", highlight=False)
            continue
        table = Table(title=title, title_justify="left")
        for column in ("id", "vector", "actions", "frames"):
            table.add_column(column)
        for env_id in info.ids:
            try:
                env = make_env(env_id)
            except SenseiError as err:
                table.add_row(env_id, "", "", escape(f"unavailable: {err}"))
                continue
            spaces = env.observation_space.spaces
            vector = describe_space(spaces["vector"]) if "vector" in spaces else "-"
            table.add_row(env_id, vector, describe_space(env.action_space), ", ".join(env.frame_names))
            env.close()
        console.print(table)
    return 0


def env_check(args: argparse.Namespace) -> int:
    """Take ``args.steps`` random steps in ``args.env``, checking the contract; report counts and speed."""
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from sensei.envs.base import make_env  # lazy for start-up time (numpy, gymnasium)

    if args.steps < 1:
        raise SenseiError(f"--steps must be at least 1, got {args.steps}")
    console = Console()
    env = make_env(args.env, obs=args.obs)
    env.action_space.seed(args.seed)
    sample_steps = set(np.linspace(0, args.steps, num=min(SAMPLED_FRAMES, args.steps + 1), dtype=int))
    saver = _FrameSaver(args.out) if args.out is not None else None

    env_seconds = 0.0
    start = time.perf_counter()
    obs, info = env.reset(seed=args.seed)
    env_seconds += time.perf_counter() - start
    _check(env, obs, info, step=0)
    counts: Counter[str] = Counter()
    scores = [float(info["oracle_score"])]
    returns, episode_return = [], 0.0
    if saver is not None:
        saver.save(0, "start", obs, info)

    with ProgressBar(args.steps, args.env, console=console, transient=True) as progress:
        for step in range(1, args.steps + 1):
            action = env.action_space.sample()
            start = time.perf_counter()
            obs, reward, terminated, truncated, info = env.step(action)
            env_seconds += time.perf_counter() - start
            _check(env, obs, info, step)
            episode_return += reward
            scores.append(float(info["oracle_score"]))
            fired = [name for name, happened in info["interactions"].items() if happened]
            if saver is not None:
                for name in fired:
                    if counts[name] == 0:
                        saver.save(step, name, obs, info)
                if step in sample_steps:
                    saver.save(step, "sample", obs, info)
            counts.update(fired)
            if terminated or truncated:
                returns.append(episode_return)
                episode_return = 0.0
                start = time.perf_counter()
                obs, info = env.reset()
                env_seconds += time.perf_counter() - start
                _check(env, obs, info, step)
            progress.advance()
    env.close()

    summary = Table(title=f"env-check {args.env}", show_header=False)
    summary.add_row("steps", str(args.steps))
    summary.add_row("steps/s", f"{args.steps / env_seconds:.0f} (reset + step only)")
    summary.add_row("episodes finished", str(len(returns)))
    if "cells" in env.observation_space.spaces:
        cells = env.observation_space["cells"]
        summary.add_row("symbolic cells", f"{cells.shape[0]}x{cells.shape[1]}, ids 0..{int(cells.high.max())}")
    if returns:
        summary.add_row("mean episode return", f"{np.mean(returns):.3f}")
    summary.add_row("oracle score mean / max", f"{np.mean(scores):.3f} / {np.max(scores):.3f}")
    if saver is not None:
        summary.add_row("PNGs saved", f"{saver.saved} in {args.out}")
    console.print(summary)
    if env.interaction_names:
        interactions = Table(title="interactions")
        interactions.add_column("interaction")
        interactions.add_column("count", justify="right")
        for name in env.interaction_names:
            interactions.add_row(name, str(counts[name]))
        console.print(interactions)
    return 0


def _check(env, obs: dict, info: dict, step: int) -> None:
    from sensei.envs.base import check_contract  # lazy for start-up time (numpy, gymnasium)

    try:
        check_contract(env, obs, info)
    except AssertionError as err:
        raise EnvError(f"{env.env_id} breaks the env contract at step {step}: {err}") from err


class _FrameSaver:
    """Writes the agent image and every annotation frame of a step as PNG files."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.saved = 0

    def save(self, step: int, reason: str, obs: dict, info: dict) -> None:
        from PIL import Image

        images = {"image": obs["image"], **info["frames"]}
        for kind, pixels in images.items():
            Image.fromarray(pixels).save(self.out / f"{step:06d}_{reason}_{kind}.png")
            self.saved += 1
