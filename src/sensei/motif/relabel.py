"""``sensei relabel``: write r_sem of a reward model into every stored step of a replay.

Each chunk is rewritten atomically with an ``r_sem`` key, then recorded in
``RUN_DIR/relabel.json`` under the model's key (weights hash + normalisation). A re-run skips
the chunks already done by the same model and redoes those scored by another one, so an
interrupted relabel resumes and swapping reward models redoes everything.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensei.data.chunks import list_chunks, load_chunk, save_chunk
from sensei.envs.base import resize
from sensei.errors import SenseiError
from sensei.motif.model import RewardModel
from sensei.progress import ProgressBar
from sensei.utils import atomic_write_text

MANIFEST_FILE = "relabel.json"


@dataclass
class RelabelReport:
    """What one relabel call did."""

    total: int  # chunks in the replay
    relabelled: int  # chunks scored by this call
    already_done: int  # chunks skipped because this model had scored them
    remaining: int  # chunks still to do (when stopped by ``limit``)
    from_frames: int  # steps scored from their kept annotation frame
    from_image: int  # steps scored from the 64x64 agent image (frame not kept), resized


def model_key(model: RewardModel, normalize: bool) -> str:
    """What identifies the r_sem values a model writes."""
    return f"{model.fingerprint}:{'normalized' if normalize else 'raw'}"


def read_manifest(run_dir: str | Path) -> dict:
    """The relabel manifest of a run (empty when none)."""
    path = Path(run_dir) / MANIFEST_FILE
    if not path.exists():
        return {"chunks": {}}
    try:
        return json.loads(path.read_text())
    except ValueError:
        warnings.warn(f"{path} is unreadable; relabelling every chunk again", stacklevel=2)
        return {"chunks": {}}


def chunk_inputs(chunk: dict[str, np.ndarray], model: RewardModel) -> tuple[np.ndarray, np.ndarray | None, int]:
    """(frames (T, H, W, 3) at the model's input size, vectors or None, number from kept frames)."""
    view = str(model.metadata.get("train_view") or "main")
    images = chunk["image"]  # (T, 64, 64, 3)
    frames = np.empty((len(images), *model.input_size, 3), np.uint8)
    mask = chunk["frame_mask"] if f"frames/{view}" in chunk else np.zeros(len(images), bool)
    kept = chunk[f"frames/{view}"] if mask.any() else None
    kept_position = np.cumsum(mask) - 1  # (T,) index into the kept frames of each masked step
    for t in range(len(images)):
        source = kept[kept_position[t]] if mask[t] else images[t]
        frames[t] = resize(source, model.input_size)
    vectors = None
    if model.uses_vector:
        if "vector" not in chunk:
            raise SenseiError("the reward model reads the observation 'vector' but the replay has none; "
                              "use a model distilled without a vector branch (--set use_vector=false)")
        vectors = chunk["vector"].astype(np.float32)
    return frames, vectors, int(mask.sum())


def relabel(run_dir: str | Path, model: RewardModel, normalize: bool = True, batch_size: int = 256,
            limit: int | None = None, checkpoint: str | None = None, progress: bool = True) -> RelabelReport:
    """Score every chunk of ``run_dir``'s replay not yet scored by ``model``; at most ``limit`` chunks."""
    run_dir = Path(run_dir)
    paths = list_chunks(run_dir)
    if not paths:
        raise SenseiError(f"{run_dir} has no replay chunks under {run_dir / 'replay'}")
    key = model_key(model, normalize)
    manifest = read_manifest(run_dir)
    done = manifest.setdefault("chunks", {})
    todo = [p for p in paths if done.get(str(p.relative_to(run_dir)), {}).get("model") != key]
    if limit is not None:
        todo, rest = todo[:limit], todo[limit:]
    else:
        rest = []
    manifest.update({"model": key, "checkpoint": checkpoint, "normalize": normalize})
    from_frames = from_image = 0
    with ProgressBar(len(todo), "relabel", enabled=progress) as bar:
        for path in todo:
            chunk = load_chunk(path)
            frames, vectors, n_frames = chunk_inputs(chunk, model)
            chunk["r_sem"] = model.score(frames, vectors, normalize=normalize, batch_size=batch_size)
            save_chunk(path, chunk)
            done[str(path.relative_to(run_dir))] = {"model": key, "from_frames": n_frames,
                                                    "from_image": len(frames) - n_frames}
            atomic_write_text(run_dir / MANIFEST_FILE, json.dumps(manifest, indent=1) + "\n")
            from_frames += n_frames
            from_image += len(frames) - n_frames
            bar.advance()
    return RelabelReport(total=len(paths), relabelled=len(todo), already_done=len(paths) - len(todo) - len(rest),
                         remaining=len(rest), from_frames=from_frames, from_image=from_image)
