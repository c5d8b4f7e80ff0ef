"""Coverage maps of grid envs (MiniGrid, MiniHack): where an exploration run spent its steps.

Every stored step the run's checkpoint counts is one visit of the agent's cell (the oracle keys
``agent_x`` / ``agent_y``), and every interaction of a finished episode (those the report's table
counts, from ``episodes.jsonl``) is placed at the cell where it happened. The heatmap is
drawn over a rendering of the map. Both families draw a new level every episode, so the
rendering is one level, the first episode's (``env.seed``): the fixed walls are exact, the
parts that move between episodes (MiniGrid's dividing wall and door, MiniHack's subroom or
doors) are one example of them, while the counts sum over every episode.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensei import paths
from sensei.config import Config
from sensei.report.plots import pyplot
from sensei.report.replay_io import episode_records, position_steps
from sensei.utils import atomic_save

TILE_PX = 16
# Schematic colours of a MiniHack level (its tiles need NetHack's glyph buffers).
_MINIHACK_RGB = {"floor": (60, 60, 60), "wall": (150, 150, 150), "door": (140, 90, 30),
                 "key": (240, 200, 40), "target": (230, 120, 30), "exit": (60, 200, 220)}
_MARKERS = ("o", "s", "D", "^", "v", "P", "X", "*")


@dataclass
class Coverage:
    """Visit and interaction counts per map cell, indexed ``[y, x]``."""

    visits: np.ndarray  # (H, W) int
    interactions: dict[str, np.ndarray]  # name -> (H, W) int: steps where it happened there
    steps: int = 0  # env steps (stored steps after an action: the checkpoint's env_steps)

    @property
    def cells_visited(self) -> int:
        """How many distinct cells the agent stood on."""
        return int((self.visits > 0).sum())


def coverage(run_dirs: list[str | os.PathLike], shape: tuple[int, int] | None = None) -> Coverage:
    """Counts summed over the replays of ``run_dirs`` (the seeds of one method), at least ``shape`` (H, W).

    Interactions count in the finished episodes only when a run logs its episodes (so that they
    equal the report's table), at every stored step otherwise."""
    steps = [position_steps(d) for d in run_dirs]
    finished = []
    for d in run_dirs:
        records = episode_records(d)
        finished.append({int(r["episode"]) for r in records if "episode" in r}
                        if (Path(d) / paths.EPISODES_FILE).exists() else None)
    height = max([int(s["y"].max()) + 1 for s in steps] + [shape[0] if shape else 0])
    width = max([int(s["x"].max()) + 1 for s in steps] + [shape[1] if shape else 0])
    visits = np.zeros((height, width), np.int64)
    interactions: dict[str, np.ndarray] = {}
    for s, done in zip(steps, finished):
        np.add.at(visits, (s["y"], s["x"]), 1)
        counted = np.ones(len(s["x"]), bool) if done is None else np.isin(s["episode"], list(done))
        for key, flags in s.items():
            if key.startswith("interaction/"):
                flags = flags & counted
                grid = interactions.setdefault(key.split("/", 1)[1], np.zeros((height, width), np.int64))
                np.add.at(grid, (s["y"][flags], s["x"][flags]), 1)
    return Coverage(visits, interactions, steps=int(sum((~s["is_first"]).sum() for s in steps)))


def map_image(cfg: Config, tile: int = TILE_PX) -> np.ndarray | None:
    """A top-down rendering of the run's first level, ``tile`` pixels per cell; None for other envs."""
    from sensei.envs.base import make_env, split_id

    family, _ = split_id(cfg.env.id)
    if family not in ("minigrid", "minihack"):
        return None
    env = make_env(cfg.env.id, max_steps=cfg.env.max_steps, obs=cfg.env.obs, **cfg.env.kwargs)
    try:
        env.reset(seed=cfg.env.seed)
        if family == "minigrid":
            return env.grid_env.grid.render(tile, None)
        return _minihack_map(env.level, tile)
    finally:
        env.close()


def _minihack_map(level, tile: int) -> np.ndarray:
    """A schematic of a MiniHack ``Level``: floor, walls, doors, key, target and exit cells."""
    cells = np.empty((*level.walls.shape, 3), np.uint8)
    cells[:] = _MINIHACK_RGB["floor"]
    cells[level.walls] = _MINIHACK_RGB["wall"]
    for name, positions in (("door", level.doors), ("key", (level.key,)), ("target", (level.target,)),
                            ("exit", (level.exit,) if level.exit is not None else ())):
        for x, y in positions:
            cells[y, x] = _MINIHACK_RGB[name]
    return cells.repeat(tile, 0).repeat(tile, 1)


def plot_coverage(runs: dict[str, list[Path]], cfg: Config, out: str | os.PathLike,
                  title: str = "Where the agent went") -> Path:
    """One panel per method (seeds summed): visits per cell as a log heatmap over the map, interactions marked."""
    from matplotlib.colors import LogNorm

    plt = pyplot()
    background = map_image(cfg)
    shape = None if background is None else (background.shape[0] // TILE_PX, background.shape[1] // TILE_PX)
    maps = {method: coverage(dirs, shape) for method, dirs in runs.items()}
    height = max(c.visits.shape[0] for c in maps.values())
    width = max(c.visits.shape[1] for c in maps.values())
    vmax = max(int(c.visits.max()) for c in maps.values())
    names = sorted({n for c in maps.values() for n, grid in c.interactions.items() if grid.any()})
    panel = 4.2
    fig, axes = plt.subplots(1, len(maps), figsize=(panel * len(maps) + 1.2, panel * height / width + 0.9),
                             squeeze=False)
    image = None
    for ax, (method, cov) in zip(axes[0], maps.items()):
        if background is not None:
            ax.imshow(background, extent=(-0.5, background.shape[1] / TILE_PX - 0.5,
                                          background.shape[0] / TILE_PX - 0.5, -0.5), interpolation="nearest")
        visits = np.ma.masked_equal(cov.visits.astype(float), 0)
        image = ax.imshow(visits, cmap="inferno", norm=LogNorm(vmin=1, vmax=max(vmax, 2)), alpha=0.75,
                          extent=(-0.5, cov.visits.shape[1] - 0.5, cov.visits.shape[0] - 0.5, -0.5),
                          interpolation="nearest")
        for k, name in enumerate(names):
            grid = cov.interactions.get(name)
            if grid is None or not grid.any():
                continue
            ys, xs = np.nonzero(grid)
            ax.scatter(xs, ys, s=18 + 60 * grid[ys, xs] / grid.max(), marker=_MARKERS[k % len(_MARKERS)],
                       facecolors="none", edgecolors=f"C{k}", linewidths=1.4, label=f"{name} ({int(grid.sum())})")
        ax.set_xlim(-0.5, width - 0.5)
        ax.set_ylim(height - 0.5, -0.5)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{method}: {cov.steps} env steps, {cov.cells_visited} cells", fontsize=9)
        if names:
            ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=2, frameon=False)
    fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8, label="visits per cell (log)")
    fig.suptitle(f"{title} ({cfg.env.id}; map: the first episode's level)", fontsize=10)
    out = Path(out)
    atomic_save(out, lambda tmp: fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight"))
    plt.close(fig)
    return out
