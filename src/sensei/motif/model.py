"""R_psi, the distilled semantic reward network (VLM-Motif), and its self-describing checkpoint.

A checkpoint is a folder holding ``model.safetensors`` (the weights) and ``metadata.json``
(architecture, input size, env, label source, training config, validation metrics and the
reward statistics used to normalise ``r_sem``). :func:`load_reward_model` needs nothing else.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from sensei.errors import ConfigError, SenseiError
from sensei.paths import MOTIF_METADATA_FILE as METADATA_FILE
from sensei.paths import MOTIF_WEIGHTS_FILE as WEIGHTS_FILE
from sensei.utils import atomic_save, atomic_write_text

FORMAT = "sensei.motif/1"
QUANTILES = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95)


@dataclass
class Architecture:
    """Shape of R_psi (paper, Suppl. "Semantic Reward Distillation: VLM-Motif")."""

    input_size: tuple[int, int]  # (H, W) of the frames R_psi reads
    channels_max: int = 64  # num_channels_max: the 3 conv layers grow to it (max/4, max/2, max)
    pool: int = 4  # the max-pool's output side, so any input size gives the same feature size
    hidden: tuple[int, ...] = (256, 512)  # the output MLP
    vector_dim: int = 0  # 0: no vector branch
    vector_hidden: tuple[int, ...] = (512, 512)  # the vector (inventory / item flag) MLP

    @property
    def channels(self) -> tuple[int, int, int]:
        return (max(1, self.channels_max // 4), max(1, self.channels_max // 2), self.channels_max)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Architecture:
        return cls(input_size=tuple(data["input_size"]), channels_max=int(data["channels_max"]),
                   pool=int(data["pool"]), hidden=tuple(data["hidden"]),
                   vector_dim=int(data["vector_dim"]), vector_hidden=tuple(data["vector_hidden"]))


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(n_in, n_out), nn.ReLU()]
    return nn.Sequential(*layers)


class RewardNet(nn.Module):
    """R_psi: 3 conv layers, max-pool, MLP to a scalar; an optional vector branch is concatenated."""

    def __init__(self, arch: Architecture):
        super().__init__()
        self.arch = arch
        convs: list[nn.Module] = []
        in_channels = 3
        for out_channels in arch.channels:
            convs += [nn.Conv2d(in_channels, out_channels, kernel_size=3, stride=2, padding=1), nn.ReLU()]
            in_channels = out_channels
        self.encoder = nn.Sequential(*convs, nn.AdaptiveMaxPool2d(arch.pool), nn.Flatten())
        features = arch.channels[-1] * arch.pool * arch.pool
        self.vector_mlp = None
        if arch.vector_dim:
            self.vector_mlp = _mlp([arch.vector_dim, *arch.vector_hidden])
            features += arch.vector_hidden[-1]
        self.head = nn.Sequential(_mlp([features, *arch.hidden]), nn.Linear(arch.hidden[-1], 1))

    def forward(self, frames: torch.Tensor, vector: torch.Tensor | None = None) -> torch.Tensor:
        """Rewards (N,) of uint8 frames (N, H, W, 3) and, with a vector branch, vectors (N, D)."""
        pixels = frames.permute(0, 3, 1, 2).float() / 255.0 - 0.5  # (N, 3, H, W)
        features = self.encoder(pixels)  # (N, C * pool * pool)
        if self.vector_mlp is not None:
            if vector is None:
                raise SenseiError("this reward model has a vector branch: pass the observation 'vector' too")
            features = torch.cat([features, self.vector_mlp(vector.float())], dim=-1)
        return self.head(features).squeeze(-1)


@dataclass
class RewardStats:
    """Statistics of R_psi's raw output over the training images, for normalising r_sem."""

    mean: float
    std: float
    quantiles: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, rewards: np.ndarray) -> RewardStats:
        qs = np.quantile(rewards, QUANTILES) if len(rewards) else np.zeros(len(QUANTILES))
        return cls(mean=float(np.mean(rewards)), std=float(np.std(rewards)),
                   quantiles={f"{q:g}": float(v) for q, v in zip(QUANTILES, qs)})

    def standardize(self, rewards: Any) -> Any:
        """``rewards`` (a number or an array) in units of the training set's std about its mean."""
        return (rewards - self.mean) / max(self.std, 1e-8)


def prepare_frames(frames: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """Frames (N, H, W, 3) uint8 resized to ``input_size`` when their size differs."""
    from sensei.envs.base import resize

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise SenseiError(f"frames must be uint8 (N, H, W, 3), got shape {frames.shape}")
    if tuple(frames.shape[1:3]) == tuple(input_size):
        return frames.astype(np.uint8, copy=False)
    return np.stack([resize(frame, tuple(input_size)) for frame in frames])


@torch.no_grad()
def raw_rewards(net: RewardNet, frames: np.ndarray, vector: np.ndarray | None = None,
                batch_size: int = 256, device: str | torch.device = "cpu") -> np.ndarray:
    """Unnormalised R_psi outputs (N,) float32, batched, frames already at the input size."""
    net.eval()
    out = np.empty(len(frames), np.float32)
    for start in range(0, len(frames), batch_size):
        stop = start + batch_size
        frames_t = torch.as_tensor(np.ascontiguousarray(frames[start:stop]), device=device)
        vector_t = None if vector is None else torch.as_tensor(vector[start:stop], device=device)
        out[start:stop] = net(frames_t, vector_t).float().cpu().numpy()
    return out


class RewardModel:
    """A loaded R_psi with its metadata: ``score`` gives r_sem for a batch of observations."""

    def __init__(self, net: RewardNet, metadata: dict[str, Any], device: str | torch.device = "cpu",
                 folder: str | os.PathLike | None = None):
        self.folder = Path(folder) if folder is not None else None  # where it was loaded from
        self.net = net.to(device).eval()
        self.metadata = metadata
        self.device = torch.device(device)
        stats = metadata.get("reward_stats") or {"mean": 0.0, "std": 1.0}
        self.stats = RewardStats(float(stats["mean"]), float(stats["std"]), dict(stats.get("quantiles", {})))

    @property
    def input_size(self) -> tuple[int, int]:
        return self.net.arch.input_size

    @property
    def uses_vector(self) -> bool:
        return self.net.arch.vector_dim > 0

    @property
    def env(self) -> str:
        """The env id of the run whose labels the model was distilled from ('' when unknown)."""
        return str(self.metadata.get("env") or "")

    @property
    def fingerprint(self) -> str:
        """Hash of the weights: two checkpoints with the same fingerprint give the same rewards."""
        return str(self.metadata.get("weights_sha256", ""))

    def score(self, frames: np.ndarray, vector: np.ndarray | None = None, normalize: bool = True,
              batch_size: int = 256, clip: float | None = None, center: bool = False) -> np.ndarray:
        """r_sem (N,) float32 of uint8 frames (N, H, W, 3), resized to the input size if needed:
        standardised with the training set's statistics (``normalize``) or only centred on their
        mean (``center``), then clipped to +-``clip``."""
        frames = prepare_frames(frames, self.input_size)
        if self.uses_vector:
            if vector is None:
                raise SenseiError("this reward model reads the observation 'vector' too; pass vector=")
            vector = np.asarray(vector, np.float32).reshape(len(frames), -1)
        else:
            vector = None
        rewards = raw_rewards(self.net, frames, vector, batch_size, self.device)
        if normalize:
            rewards = self.stats.standardize(rewards)
        elif center:
            rewards = rewards - self.stats.mean
        if clip is not None:
            rewards = np.clip(rewards, -clip, clip)
        return rewards.astype(np.float32)


def check_env(model: RewardModel, env_id: str, allow_mismatch: bool = False) -> None:
    """A ConfigError when ``model`` was distilled on another env than ``env_id`` (unless ``allow_mismatch``;
    either id unknown passes)."""
    if model.env and env_id and model.env != env_id and not allow_mismatch:
        where = model.folder or "the reward model"
        raise ConfigError(f"{where} was distilled on {model.env!r} but this run's env is {env_id!r}; use a reward "
                          "model of this env, or pass --allow-env-mismatch (motif.allow_env_mismatch=true) "
                          "to use it anyway")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_reward_model(folder: str | os.PathLike, net: RewardNet, metadata: dict[str, Any]) -> dict[str, Any]:
    """Write weights then metadata (with the weights' hash) atomically; returns the metadata written."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {name: t.detach().cpu().contiguous() for name, t in net.state_dict().items()}
    atomic_save(folder / WEIGHTS_FILE, lambda tmp: save_file(tensors, tmp, metadata={"format": FORMAT}))
    metadata = {"format": FORMAT, **metadata, "architecture": _arch_dict(net.arch),
                "input_size": list(net.arch.input_size), "weights_sha256": _sha256(folder / WEIGHTS_FILE)}
    atomic_write_text(folder / METADATA_FILE, json.dumps(metadata, indent=2, sort_keys=False) + "\n")
    return metadata


def _arch_dict(arch: Architecture) -> dict[str, Any]:
    data = asdict(arch)
    data["input_size"] = list(arch.input_size)
    data["hidden"] = list(arch.hidden)
    data["vector_hidden"] = list(arch.vector_hidden)
    data["channels"] = list(arch.channels)
    return data


def checkpoint_is_complete(folder: str | os.PathLike) -> bool:
    """True when the folder holds weights and metadata that belong together (hash matches)."""
    folder = Path(folder)
    try:
        metadata = json.loads((folder / METADATA_FILE).read_text())
        return metadata.get("weights_sha256") == _sha256(folder / WEIGHTS_FILE)
    except (OSError, ValueError):
        return False


def load_reward_model(folder: str | os.PathLike, device: str | torch.device = "cpu") -> RewardModel:
    """Load a checkpoint folder written by ``sensei distill`` (safetensors + JSON metadata alone)."""
    folder = Path(folder)
    weights, meta_path = folder / WEIGHTS_FILE, folder / METADATA_FILE
    if not weights.exists() or not meta_path.exists():
        raise SenseiError(f"{folder} is not a reward-model checkpoint: it needs {WEIGHTS_FILE} and "
                          f"{METADATA_FILE} (written by `sensei distill`)")
    try:
        metadata = json.loads(meta_path.read_text())
    except ValueError as err:
        raise SenseiError(f"{meta_path} is not valid JSON ({err})", fix="re-run `sensei distill`") from err
    if metadata.get("format") != FORMAT:
        raise SenseiError(f"{meta_path}: unknown checkpoint format {metadata.get('format')!r} (expected {FORMAT})")
    if metadata.get("weights_sha256") != _sha256(weights):
        raise SenseiError(f"{folder}: weights and metadata do not belong together (interrupted write?)",
                          fix="re-run `sensei distill` on the same folder to repair it")
    net = RewardNet(Architecture.from_dict(metadata["architecture"]))
    net.load_state_dict(load_file(str(weights)))
    return RewardModel(net, metadata, device, folder=folder)
