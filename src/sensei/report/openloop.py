"""Open-loop world-model predictions (DreamerV3's report): observe a few frames, imagine the rest.

For K replayed sequences the world model filters the first ``context`` frames with its
posterior, then rolls its prior forward under the *replayed* actions and decodes every
imagined state. The pictures: a strip with truth / prediction / |error| rows per sequence
(context frames then every few imagined ones), the per-step image error, and the predicted
r_sem and r_dis under them; an animated GIF of the same, its rows labelled at the left.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sensei.envs.base import draw_cells, resize
from sensei.report.plots import pyplot, save_figure
from sensei.report.replay_io import sequence_windows
from sensei.report.video import CURVE_COLORS, frames_with_curves, write_video
from sensei.utils import atomic_write_text

CONTEXT = 5
HORIZON = 45
SEQUENCES = 4
GAP = 2  # pixels between strip tiles
MAX_COLUMNS = 14  # strip columns: the context frames, then evenly spaced imagined ones
ROW_LABELS = ("truth", "pred", "error")  # the rows of each sequence, top to bottom
LABEL_WIDTH = 36  # pixels left of the animation's tiles for the row labels


@dataclass
class OpenLoop:
    """Open-loop predictions of K sequences of T steps (the first ``context`` observed)."""

    truth: np.ndarray  # (K, T, 64, 64, 3) uint8
    prediction: np.ndarray  # (K, T, 64, 64, 3) uint8, decoded posterior (t < context) / prior states
    context: int
    curves: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (K, T): r_sem, r_dis, replay r_sem

    @property
    def error(self) -> np.ndarray:
        """Per-step image MSE (K, T) in [0, 1] pixel units."""
        diff = self.truth.astype(np.float32) / 255.0 - self.prediction.astype(np.float32) / 255.0
        return (diff ** 2).mean(axis=(2, 3, 4))

    def summary(self) -> dict[str, float | list[float]]:
        """Mean image MSE over the context and the imagined steps, and the per-step curve."""
        error = self.error
        return {"mse_context": float(error[:, :self.context].mean()),
                "mse_imagined": float(error[:, self.context:].mean()),
                "mse_per_step": [float(v) for v in error.mean(0)]}


@torch.no_grad()
def predict(agent, windows: list[dict[str, np.ndarray]], context: int = CONTEXT, seed: int = 0) -> OpenLoop:
    """Run ``agent``'s world model open loop over replay ``windows`` (from ``sequence_windows``).

    Latents are sampled as in imagination, from a forked torch RNG seeded with ``seed``, so
    calling this during training leaves the run's random streams untouched.
    """
    wm, rssm = agent.world_model, agent.world_model.rssm
    device = agent.device
    batch = {key: torch.as_tensor(np.stack([w[key] for w in windows]), device=device)
             for key in windows[0] if all(key in w for w in windows)}
    image = batch["image"]  # (K, T, 64, 64, 3) uint8
    action = batch["action"].float()  # (K, T, A): the replay stores the policy's normalised actions
    length = image.shape[1]
    was_training = wm.training
    wm.eval()
    devices = [device] if device.type == "cuda" else []
    try:
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed)
            embed = wm.embed({key: value[:, :context] for key, value in batch.items()})
            deter, stoch, _ = rssm.observe(embed, action[:, :context], batch["is_first"][:, :context].bool())
            deters, stochs = list(deter.unbind(1)), list(stoch.unbind(1))
            for t in range(context, length):
                deters.append(rssm.dynamics(deters[-1], stochs[-1], action[:, t]))
                stochs.append(rssm.sample(rssm.prior(deters[-1])))
        deter, stoch = torch.stack(deters, 1), torch.stack(stochs, 1)  # (K, T, deter), (K, T, S*K)
        feat = wm.feat(deter, stoch)
        decoded = wm.decode(feat.flatten(0, 1)).cpu().numpy()
        curves: dict[str, np.ndarray] = {}
        if "r_sem" in wm.heads:
            curves["r_sem (predicted)"] = wm.predict("r_sem", feat).float().cpu().numpy()
        if "r_sem" in batch:
            curves["r_sem (replay)"] = batch["r_sem"].float().cpu().numpy()
        if agent.ensemble is not None:
            # r_dis of the transition into step t, from (h_{t-1}, z_{t-1}, a_t); none into step 0.
            r_dis = agent.disagreement(deter[:, :-1].flatten(0, 1), stoch[:, :-1].flatten(0, 1),
                                       action[:, 1:].flatten(0, 1)).view(len(windows), length - 1)
            curves["r_dis"] = np.concatenate([np.full((len(windows), 1), np.nan),
                                              r_dis.float().cpu().numpy()], 1)
    finally:
        wm.train(was_training)
    if wm.obs_key == "cells":  # a symbolic model: the true and the decoded cells drawn as the env's tiles
        truth = _drawn(agent.cfg.env.id, batch["cells"].cpu().numpy())
        prediction = _drawn(agent.cfg.env.id, decoded.reshape(batch["cells"].shape))
    else:
        truth, prediction = image.cpu().numpy(), decoded.reshape(image.shape)
    return OpenLoop(truth=truth, prediction=prediction, context=context, curves=curves)


def _drawn(env_id: str, cells: np.ndarray) -> np.ndarray:
    """Symbolic cells (K, T, rows, cols) drawn as the env's tiles at the agent's 64x64."""
    drawn = draw_cells(env_id, cells)  # (K, T, H, W, 3)
    flat = [resize(frame, 64) for frame in drawn.reshape(-1, *drawn.shape[-3:])]
    return np.stack(flat).reshape(*cells.shape[:2], 64, 64, 3)


def strip_columns(length: int, context: int, max_columns: int = MAX_COLUMNS) -> list[int]:
    """The steps shown in the strip: every context step, then evenly spaced imagined ones ending at the last."""
    imagined = length - context
    shown = max(1, min(imagined, max_columns - context))
    stride = imagined / shown
    return list(range(context)) + [context + int(round((j + 1) * stride)) - 1 for j in range(shown)]


def strip(result: OpenLoop, columns: list[int] | None = None) -> np.ndarray:
    """The strip image: per sequence a truth, a prediction and an |error| row over ``columns``.

    Shape ``(3K * (64 + GAP) - GAP, C * (64 + GAP) - GAP, 3)`` uint8, white gaps between tiles.
    """
    columns = columns if columns is not None else strip_columns(result.truth.shape[1], result.context)
    error = np.abs(result.truth.astype(np.int16) - result.prediction.astype(np.int16)).astype(np.uint8)
    rows = [r for k in range(len(result.truth)) for r in (result.truth[k], result.prediction[k], error[k])]
    tile = result.truth.shape[2]
    step = tile + GAP
    out = np.full((len(rows) * step - GAP, len(columns) * step - GAP, 3), 255, np.uint8)
    for i, row in enumerate(rows):
        for j, t in enumerate(columns):
            out[i * step:i * step + tile, j * step:j * step + tile] = row[t]
    return out


def plot_strip(result: OpenLoop, out: str | os.PathLike, title: str = "Open-loop world-model predictions") -> Path:
    """The strip with row labels and step numbers, and under it the image error, r_sem and r_dis per step."""
    return save_figure(_strip_figure(result, title), out)


def strip_figure_pixels(result: OpenLoop, title: str = "Open-loop world-model predictions") -> np.ndarray:
    """What :func:`plot_strip` draws, as an (H, W, 3) uint8 array (for loggers)."""
    fig = _strip_figure(result, title)
    fig.tight_layout()
    fig.canvas.draw()
    pixels = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    pyplot().close(fig)
    return pixels


def _strip_figure(result: OpenLoop, title: str):
    plt = pyplot()
    columns = strip_columns(result.truth.shape[1], result.context)
    image = strip(result, columns)
    curves = {"image MSE": result.error, **result.curves}
    width = max(7.0, image.shape[1] / 110)
    strip_height = width * image.shape[0] / image.shape[1]
    fig = plt.figure(figsize=(width, strip_height + 1.5 * len(curves) + 0.6))
    grid = fig.add_gridspec(1 + len(curves), 1, height_ratios=[strip_height] + [1.5] * len(curves))
    ax = fig.add_subplot(grid[0])
    ax.imshow(image, interpolation="nearest")
    step = result.truth.shape[2] + GAP
    ax.set_xticks([j * step + step / 2 for j in range(len(columns))])
    ax.set_xticklabels([str(t) for t in columns], fontsize=7)
    labels = [f"{name} {k}" for k in range(len(result.truth)) for name in ROW_LABELS]
    ax.set_yticks([i * step + step / 2 for i in range(len(labels))])
    ax.set_yticklabels(labels, fontsize=7)
    ax.axvline(result.context * step - GAP / 2, color="red", linewidth=1.5)
    ax.set_title(f"{title}: {result.context} observed steps | imagined under the replayed actions "
                 "(columns = step)", fontsize=9)
    steps = np.arange(result.truth.shape[1])
    for i, (name, values) in enumerate(curves.items()):
        cax = fig.add_subplot(grid[1 + i])
        for k, row in enumerate(np.atleast_2d(values)):
            cax.plot(steps, row, color=CURVE_COLORS[k % len(CURVE_COLORS)], linewidth=1.2, label=f"seq {k}")
        cax.axvline(result.context - 0.5, color="red", linewidth=1.0)
        cax.set_ylabel(name, fontsize=8)
        cax.tick_params(labelsize=7)
        if i == 0:
            cax.legend(fontsize=6, ncol=len(result.truth), loc="upper left")
    cax.set_xlabel("step (red line: end of the observed context)")
    return fig


def animation_frames(result: OpenLoop) -> np.ndarray:
    """(T, H, W, 3) frames: the K sequences side by side (truth / prediction / |error| rows, labelled at
    the left), curves under."""
    tile, gap = result.truth.shape[2], GAP
    error = np.abs(result.truth.astype(np.int16) - result.prediction.astype(np.int16)).astype(np.uint8)
    count, length = result.truth.shape[:2]
    grid = np.full((length, 3 * (tile + gap) + 4, LABEL_WIDTH + count * (tile + gap) - gap, 3), 255, np.uint8)
    grid[:, 4:, :LABEL_WIDTH] = _row_labels(grid.shape[1] - 4, tile, gap)
    for k in range(count):
        x = LABEL_WIDTH + k * (tile + gap)
        for r, rows in enumerate((result.truth, result.prediction, error)):
            grid[:, 4 + r * (tile + gap):4 + r * (tile + gap) + tile, x:x + tile] = rows[k]
    # A bar over the tiles: green while observing, red while imagining.
    grid[:result.context, :3] = (40, 160, 40)
    grid[result.context:, :3] = (200, 40, 40)
    return frames_with_curves(grid, {"image MSE": result.error, **result.curves}, boundary=result.context,
                              min_width=2 * tile)


def _row_labels(height: int, tile: int, gap: int) -> np.ndarray:
    """(height, LABEL_WIDTH, 3) uint8: the names of the three rows, black on white, centred on each row."""
    from PIL import Image, ImageDraw

    image = Image.new("RGB", (LABEL_WIDTH, height), "white")
    draw = ImageDraw.Draw(image)
    for r, name in enumerate(ROW_LABELS):
        draw.text((2, r * (tile + gap) + tile // 2 - 5), name, fill="black")
    return np.asarray(image)


def write_openloop(agent, run_dir: str | os.PathLike, out_dir: str | os.PathLike, count: int = SEQUENCES,
                   context: int = CONTEXT, horizon: int = HORIZON, seed: int = 0) -> dict[str, Path] | None:
    """Write ``openloop.png``, ``openloop.gif`` and ``openloop.json`` for a run; None if no window fits."""
    result = openloop_from_run(agent, run_dir, count, context, horizon, seed)
    if result is None:
        return None
    out_dir = Path(out_dir)
    paths = {"strip": plot_strip(result, out_dir / "openloop.png"),
             "animation": write_video(animation_frames(result), out_dir / "openloop.gif", fps=6)}
    paths["summary"] = out_dir / "openloop.json"
    atomic_write_text(paths["summary"], json.dumps(
        {"context": context, "imagined": result.truth.shape[1] - context, "sequences": len(result.truth),
         **result.summary()}, indent=1))
    return paths


def openloop_from_run(agent, run_dir: str | os.PathLike, count: int = SEQUENCES, context: int = CONTEXT,
                      horizon: int = HORIZON, seed: int = 0) -> OpenLoop | None:
    """Predictions over ``count`` windows of ``context + horizon`` steps of a run's replay.

    Runs with shorter episodes get a half (then a quarter) of ``horizon``; None if even that fits nowhere.
    """
    for imagined in (horizon, horizon // 2, horizon // 4):
        windows = sequence_windows(run_dir, count, context + imagined, np.random.default_rng(seed))
        if windows:
            return predict(agent, windows, context, seed)
    return None


def log_openloop(logger, agent, run_dir: str | os.PathLike, step: int, count: int = SEQUENCES) -> bool:
    """Log the strip with its curves (as an image) and the mean errors at ``step``; False while no
    window is on disk yet."""
    result = openloop_from_run(agent, run_dir, count, seed=step)
    if result is None:
        return False
    logger.add_image("openloop/strip", strip_figure_pixels(result), step, dataformats="HWC")
    summary = result.summary()
    logger.add_scalar("openloop/mse_context", summary["mse_context"], step)
    logger.add_scalar("openloop/mse_imagined", summary["mse_imagined"], step)
    return True
