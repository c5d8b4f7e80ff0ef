"""``sensei plot-reward``: r_sem over one episode with a strip of numbered frames (paper, "Semantic
exploration rewards for example trajectories")."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensei.data import reader
from sensei.errors import SenseiError
from sensei.motif.model import RewardModel
from sensei.motif.relabel import MODEL_KEYS, model_inputs, model_view
from sensei.utils import atomic_save


@dataclass
class Episode:
    """The stored steps of one episode, in order."""

    episode_id: int
    r_sem: np.ndarray  # (T,) float32
    frames: list[np.ndarray]  # T frames: the annotation frame where kept, else the agent image
    interactions: dict[str, np.ndarray]  # name -> (T,) bool


def load_episode(run_dir: str | Path, episode_id: int, model: RewardModel | None = None,
                 view: str = "main") -> Episode:
    """Gather one episode; r_sem comes from ``model`` when given, else from the relabelled replay."""
    views = tuple(dict.fromkeys((view, model_view(model)) if model is not None else (view,)))
    steps = reader.load_episode(run_dir, episode_id, keys=(*MODEL_KEYS, "r_sem", "interaction/"), views=views)
    if model is not None:
        frames, vectors, _ = model_inputs(steps, model)
        r_sem = model.score(frames, vectors)
    elif "r_sem" in steps.values:
        r_sem = steps.values["r_sem"]
    else:
        raise SenseiError(f"episode {episode_id} of {run_dir} has no r_sem: run `sensei relabel {run_dir} "
                          "--motif CKPT` first or pass --motif CKPT")
    images = steps.values["image"]
    frames = [images[t] if frame is None else frame for t, frame in enumerate(steps.frames[view])]
    interactions = {key.split("/", 1)[1]: values for key, values in steps.values.items()
                    if key.startswith("interaction/")}
    return Episode(episode_id, np.asarray(r_sem, np.float32), frames, interactions)


def choose_steps(r_sem: np.ndarray, count: int) -> list[int]:
    """``count`` steps to show: the first, the last, then by turns the largest jumps and highest values.

    Jumps are where something happened (r_sem on a plateau says little about which frame to show);
    chosen steps are kept ``length / (2 count)`` apart.
    """
    length = len(r_sem)
    if length <= count:
        return list(range(length))
    chosen = {0, length - 1}
    spacing = max(1, length // (2 * count))
    jumps = np.abs(np.diff(r_sem, prepend=r_sem[0]))
    by_jump, by_value = np.argsort(-jumps, kind="stable"), np.argsort(-r_sem, kind="stable")
    candidates = [int(t) for pair in zip(by_jump, by_value) for t in pair]
    for t in candidates:
        if len(chosen) >= count:
            break
        if all(abs(t - c) >= spacing for c in chosen):
            chosen.add(t)
    return sorted(chosen)


def plot_episode(episode: Episode, out_png: str | Path, steps: list[int] | None = None,
                 n_frames: int = 6, title: str | None = None) -> Path:
    """Save the r_sem curve of ``episode`` with numbered frames at ``steps`` as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    length = len(episode.r_sem)
    steps = choose_steps(episode.r_sem, n_frames) if steps is None else sorted(set(steps))
    bad = [s for s in steps if not 0 <= s < length]
    if bad:
        raise SenseiError(f"steps {bad} are outside the episode (0..{length - 1})")
    fig = plt.figure(figsize=(max(8.0, 1.6 * len(steps)), 5.2), dpi=120)
    grid = fig.add_gridspec(2, len(steps), height_ratios=[1.0, 1.4], hspace=0.25)
    for number, step in enumerate(steps, start=1):
        ax = fig.add_subplot(grid[0, number - 1])
        ax.imshow(episode.frames[step], interpolation="nearest")
        ax.set_title(f"{number}: t={step}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    curve = fig.add_subplot(grid[1, :])
    curve.plot(np.arange(length), episode.r_sem, color="#7b3294", linewidth=1.6, label="$r^{sem}_t$")
    for number, step in enumerate(steps, start=1):
        curve.plot(step, episode.r_sem[step], "o", color="black", markersize=4)
        curve.annotate(str(number), (step, episode.r_sem[step]), textcoords="offset points", xytext=(0, 6),
                       ha="center", fontsize=9, fontweight="bold")
    colors = plt.get_cmap("tab10")
    for i, (name, happened) in enumerate(sorted(episode.interactions.items())):
        for j, t in enumerate(np.flatnonzero(happened)):
            curve.axvline(t, color=colors(i % 10), linestyle="--", linewidth=0.9, alpha=0.8,
                          label=name if j == 0 else None)
    curve.set_xlim(-0.5, length - 0.5)
    curve.set_xlabel("step in episode")
    curve.set_ylabel("semantic reward $r^{sem}_t$")
    curve.grid(alpha=0.3)
    curve.legend(loc="upper left", fontsize=8)
    fig.suptitle(title or f"Semantic reward r_sem over one episode ({length} steps)", fontsize=11)
    out_png = Path(out_png)
    atomic_save(out_png, lambda tmp: fig.savefig(tmp, format="png", bbox_inches="tight"))
    plt.close(fig)
    return out_png
