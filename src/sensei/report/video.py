"""Animations: frames with reward curves drawn under them (and a cursor at the current step), GIF / MP4.

MP4 needs ``imageio-ffmpeg`` (``pip install 'sensei[video]'``); without it :func:`write_video`
writes a GIF instead. GIFs are also what a markdown report can embed.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sensei.report.plots import pyplot
from sensei.utils import atomic_write_bytes

CURVE_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
CURSOR_RGB = (220, 30, 30)
MIN_WIDTH = 384  # pixels; narrow frames are upscaled so the curves under them stay legible


def can_write_mp4() -> bool:
    """Whether ``imageio-ffmpeg`` (the MP4 encoder) is installed."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def upscale(frames: np.ndarray, factor: int) -> np.ndarray:
    """Nearest-neighbour upscaling of (..., H, W, 3) frames by an integer ``factor``."""
    if factor <= 1:
        return frames
    return frames.repeat(factor, axis=-3).repeat(factor, axis=-2)


def _pad_to(frames: np.ndarray, multiple: int) -> np.ndarray:
    """Pad (T, H, W, 3) with black so H and W are multiples of ``multiple`` (video codecs need it)."""
    height, width = frames.shape[1:3]
    pad_h, pad_w = -height % multiple, -width % multiple
    if not (pad_h or pad_w):
        return frames
    return np.pad(frames, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)))


def curve_panel(curves: dict[str, np.ndarray], width: int, height_per_curve: int = 70,
                marks: dict[str, np.ndarray] | None = None, boundary: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``curves`` ({name: (T,) or (K, T)}) as stacked panels ``width`` pixels wide.

    Returns the RGB image (H, width, 3) and the pixel column of every step t (T,), for
    drawing a cursor. ``marks`` ({name: (T,) bool}) are drawn as ticks along the x axis
    (e.g. the steps where an interaction happened); ``boundary`` draws a dashed line
    before that step (the end of an open-loop context).
    """
    plt = pyplot()
    names = list(curves)
    length = int(np.asarray(curves[names[0]]).shape[-1])
    dpi = 100
    fig, axes = plt.subplots(len(names), 1, figsize=(width / dpi, height_per_curve * len(names) / dpi),
                             dpi=dpi, sharex=True, squeeze=False)
    steps = np.arange(length)
    for ax, name in zip(axes[:, 0], names):
        values = np.atleast_2d(np.asarray(curves[name], dtype=float))
        for k, row in enumerate(values):
            ax.plot(steps, row, color=CURVE_COLORS[k % len(CURVE_COLORS)], linewidth=1.2)
        ax.text(0.005, 0.96, name, transform=ax.transAxes, fontsize=7, va="top",
                bbox=dict(facecolor="white", alpha=0.7, linewidth=0, pad=1))
        ax.tick_params(labelsize=6, length=2, pad=1)
        if boundary is not None:
            ax.axvline(boundary - 0.5, color="grey", linestyle="--", linewidth=0.8)
        ax.set_xlim(-0.5, length - 0.5)
    for k, (name, flags) in enumerate((marks or {}).items()):
        ax = axes[-1, 0]
        hits = np.flatnonzero(np.asarray(flags, bool))
        if len(hits):
            ax.plot(hits, np.full(len(hits), ax.get_ylim()[0]), "^", markersize=4,
                    color=CURVE_COLORS[(k + 2) % len(CURVE_COLORS)], label=name, clip_on=False)
    if marks and any(np.any(v) for v in marks.values()):
        axes[-1, 0].legend(fontsize=5, loc="upper left", frameon=False, ncol=3)
    fig.subplots_adjust(left=min(0.16, 45 / width), right=0.98, top=0.97, bottom=0.18 / len(names) + 0.05, hspace=0.25)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    display = axes[-1, 0].transData.transform(np.stack([steps, np.zeros(length)], 1))
    columns = np.clip(np.round(display[:, 0] * image.shape[1] / fig.bbox.width).astype(int), 0, image.shape[1] - 1)
    plt.close(fig)
    return image, columns


def frames_with_curves(frames: np.ndarray, curves: dict[str, np.ndarray],
                       marks: dict[str, np.ndarray] | None = None, boundary: int | None = None,
                       min_width: int = MIN_WIDTH) -> np.ndarray:
    """(T, H, W, 3) uint8 frames -> (T, H' + P, W', 3): each frame above the curves, a cursor at its step.

    Frames narrower than ``min_width`` are upscaled by an integer factor first.
    """
    frames = np.asarray(frames, np.uint8)
    frames = upscale(frames, -(-min_width // frames.shape[2]))
    width = frames.shape[2]
    panel, columns = curve_panel(curves, width, marks=marks, boundary=boundary)
    out = np.empty((len(frames), frames.shape[1] + panel.shape[0], width, 3), np.uint8)
    out[:, :frames.shape[1]] = frames
    out[:, frames.shape[1]:] = panel
    for t in range(len(frames)):
        x = columns[min(t, len(columns) - 1)]
        out[t, frames.shape[1]:, max(x - 1, 0):x + 1] = CURSOR_RGB
    return out


def write_video(frames: np.ndarray, path: str | os.PathLike, fps: float = 8.0) -> Path:
    """Write (T, H, W, 3) uint8 frames atomically; ``.mp4`` falls back to ``.gif`` without imageio-ffmpeg.

    Returns the path written (its suffix says which format it is).
    """
    import imageio.v3 as iio

    path = Path(path)
    frames = np.asarray(frames, np.uint8)
    if path.suffix == ".mp4" and not can_write_mp4():
        path = path.with_suffix(".gif")
    if path.suffix == ".mp4":
        data = iio.imwrite("<bytes>", _pad_to(frames, 16), extension=".mp4", fps=fps)
    elif path.suffix == ".gif":
        data = iio.imwrite("<bytes>", frames, extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        raise ValueError(f"video path {path} must end in .mp4 or .gif")
    atomic_write_bytes(path, data)
    return path
