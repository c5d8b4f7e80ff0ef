"""``sensei relabel``: write r_sem of a reward model into every stored step of a replay.

Each chunk is rewritten atomically with an ``r_sem`` key, then recorded in
``RUN_DIR/relabel.json`` under the model's key (weights hash + normalisation). A re-run skips
the chunks already done by the same model and redoes those scored by another one (or changed since,
by size and modification time), so an interrupted relabel resumes, swapping reward models redoes
everything and a chunk damaged after it was relabelled is read again (and reported).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensei import guard
from sensei.data.reader import Steps, add_step_key, chunk_names, read_chunk
from sensei.envs.base import resize
from sensei.errors import SenseiError
from sensei.motif.model import RewardModel, check_env
from sensei.paths import RELABEL_MANIFEST_FILE, REPLAY_DIR
from sensei.progress import ProgressBar
from sensei.utils import atomic_write_text

#: The per-step keys R_psi reads besides its view's annotation frames.
MODEL_KEYS = ("image", "vector")


@dataclass
class RelabelReport:
    """What one relabel call did."""

    total: int  # chunks in the replay
    relabelled: int  # chunks scored by this call
    already_done: int  # chunks skipped because this model had scored them
    remaining: int  # chunks still to do (when stopped by ``limit``)
    from_frames: int  # steps scored from their kept annotation frame
    from_image: int  # steps scored from the 64x64 agent image (frame not kept), resized


def model_key(model: RewardModel, normalize: bool, clip: float | None = None, center: bool = False) -> str:
    """What identifies the r_sem values a model writes."""
    key = f"{model.fingerprint}:{'normalized' if normalize else 'centered' if center else 'raw'}"
    return key if clip is None else f"{key}:clip{clip:g}"


def read_manifest(run_dir: str | Path) -> dict:
    """The relabel manifest of a run (empty when none)."""
    path = Path(run_dir) / RELABEL_MANIFEST_FILE
    if not path.exists():
        return {"chunks": {}}
    try:
        return json.loads(path.read_text())
    except ValueError:
        warnings.warn(f"{path} is unreadable; relabelling every chunk again", stacklevel=2)
        return {"chunks": {}}


def model_view(model: RewardModel) -> str:
    """The annotation frame ``model`` was trained on."""
    return str(model.metadata.get("train_view") or "main")


def model_inputs(steps: Steps, model: RewardModel) -> tuple[np.ndarray, np.ndarray | None, int]:
    """(frames (T, H, W, 3) at the model's input size, vectors or None, number from kept frames).

    ``steps`` (read with :data:`MODEL_KEYS` and the model's view) gives each step's kept annotation
    frame, or its 64x64 agent image where none was kept.
    """
    images = steps.values["image"]  # (T, 64, 64, 3)
    kept = steps.frames.get(model_view(model), [None] * len(steps))
    frames = np.empty((len(steps), *model.input_size, 3), np.uint8)
    for t, frame in enumerate(kept):
        frames[t] = resize(images[t] if frame is None else frame, model.input_size)
    vectors = None
    if model.uses_vector:
        if "vector" not in steps.values:
            raise SenseiError("the reward model reads the observation 'vector' but the replay has none; "
                              "use a model distilled without a vector branch (--set use_vector=false)")
        vectors = steps.values["vector"].astype(np.float32)
    return frames, vectors, sum(frame is not None for frame in kept)


def _file_id(path: Path) -> list[int]:
    """(size, mtime in ns) of a chunk file: a chunk changed after it was relabelled is relabelled again."""
    st = path.stat()
    return [st.st_size, st.st_mtime_ns]


def relabel(run_dir: str | Path, model: RewardModel, normalize: bool = True, batch_size: int = 256,
            limit: int | None = None, checkpoint: str | None = None, progress: bool = True,
            clip: float | None = None, allow_env_mismatch: bool = False, center: bool = False) -> RelabelReport:
    """Score every chunk of ``run_dir``'s replay not yet scored by ``model`` (or changed since), standardised
    when ``normalize`` (else centred when ``center``) and clipped to +-``clip`` (pass
    ``sensei.config.variants.reward_options(run_cfg)`` so the
    relabelled r_sem matches what exploration stores); at most ``limit`` chunks. A model distilled on
    another env than the run's is refused unless ``allow_env_mismatch``."""
    from sensei.labeling.job import env_id_of

    run_dir = Path(run_dir)
    names = chunk_names(run_dir)
    if not names:
        raise SenseiError(f"{run_dir} has no replay chunks under {run_dir / REPLAY_DIR}")
    check_env(model, env_id_of(run_dir), allow_env_mismatch)
    key = model_key(model, normalize, clip, center)
    manifest = read_manifest(run_dir)
    done = manifest.setdefault("chunks", {})
    todo = [name for name in names if done.get(name, {}).get("model") != key
            or done[name].get("file", _file_id(run_dir / name)) != _file_id(run_dir / name)]
    if limit is not None:
        todo, rest = todo[:limit], todo[limit:]
    else:
        rest = []
    manifest.update({"model": key, "checkpoint": checkpoint, "normalize": normalize, "center": center})
    from_frames = from_image = 0

    with guard.hold(run_dir), ProgressBar(len(todo), "relabel", enabled=progress) as bar:  # no trainer meanwhile
        for name in todo:
            steps = read_chunk(run_dir, name, keys=MODEL_KEYS, views=(model_view(model),))
            frames, vectors, n_frames = model_inputs(steps, model)
            add_step_key(run_dir, name, "r_sem",
                         model.score(frames, vectors, normalize=normalize, batch_size=batch_size, clip=clip,
                                     center=center))
            done[name] = {"model": key, "from_frames": n_frames, "from_image": len(frames) - n_frames,
                          "file": _file_id(run_dir / name)}
            atomic_write_text(run_dir / RELABEL_MANIFEST_FILE, json.dumps(manifest, indent=1) + "\n")
            from_frames += n_frames
            from_image += len(frames) - n_frames
            bar.advance()
    return RelabelReport(total=len(names), relabelled=len(todo), already_done=len(names) - len(todo) - len(rest),
                         remaining=len(rest), from_frames=from_frames, from_image=from_image)
