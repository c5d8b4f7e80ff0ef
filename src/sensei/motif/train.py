"""Training R_psi on preferences: Bradley-Terry cross-entropy, best-validation checkpoint, resume.

A training folder holds ``split.json`` (train/val pair keys), ``state.pt`` (everything needed
to resume, written atomically after each epoch), ``metrics.jsonl`` (one line per epoch) and
the kept checkpoint (``model.safetensors`` + ``metadata.json``: the epoch with the lowest
validation loss so far); names in :mod:`sensei.paths`. Re-running on the same folder resumes after
the last finished epoch (more ``epochs`` extend it), with the settings :data:`DISTILL_RULES` fix.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from sensei import __version__
from sensei.config import DistillConfig
from sensei.errors import SenseiError
from sensei.motif.data import (
    LABEL_A,
    LABEL_B,
    LABEL_TIE,
    PreferenceData,
    apply_split,
    load_split,
    make_split,
    save_split,
)
from sensei.motif.model import (
    Architecture,
    RewardNet,
    RewardStats,
    checkpoint_is_complete,
    raw_rewards,
    save_reward_model,
)
from sensei.paths import METRICS_FILE, MOTIF_METADATA_FILE, MOTIF_SPLIT_FILE, MOTIF_STATE_FILE
from sensei.progress import ProgressBar
from sensei.results import TrainResult
from sensei.rundir import ResumeRules
from sensei.utils import atomic_torch_save, atomic_write_text, clean_tmp_files, resolve_device, verified_torch_load

#: The fields that change what a training folder computes; a resume refuses to mix them.
DISTILL_RULES = ResumeRules(fixed=("batch_size", "lr", "weight_decay", "channels_max", "pool", "use_vector",
                                   "val_fraction", "seed"))


def preference_targets(labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(P(a preferred) soft target, keep mask): label 0 -> 1, 1 -> 0, 2 (tie) -> 0.5, 3 dropped."""
    target = torch.full(labels.shape, 0.5, dtype=torch.float32, device=labels.device)
    target = torch.where(labels == LABEL_A, 1.0, target)
    target = torch.where(labels == LABEL_B, 0.0, target)
    keep = (labels == LABEL_A) | (labels == LABEL_B) | (labels == LABEL_TIE)
    return target, keep


def preference_loss(reward_a: torch.Tensor, reward_b: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Bradley-Terry cross-entropy (paper, "Reward function distillation"): P(a > b) = sigmoid(R(a) - R(b)).

    Soft targets for ties (0.5/0.5); label 3 (no clue) contributes nothing. Labels are canonical,
    i.e. about (a, b) as stored, not the order the annotator saw.
    """
    target, keep = preference_targets(labels)
    logits = reward_a - reward_b  # (B,) log-odds that a is preferred
    if not bool(keep.any()):
        return logits.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logits[keep], target[keep])


def evaluate(net: RewardNet, data: PreferenceData, batch_size: int = 256,
             device: torch.device | str = "cpu") -> dict[str, float]:
    """Mean preference loss and accuracy on non-tie pairs of ``data``."""
    if len(data) == 0:
        return {"loss": float("nan"), "accuracy": float("nan"), "pairs": 0}
    steps = data.used_steps()
    vectors = data.vectors[steps] if net.arch.vector_dim else None
    rewards = np.zeros(len(data.frames), np.float32)
    rewards[steps] = raw_rewards(net, data.frames[steps], vectors, batch_size, device)
    reward_a = torch.from_numpy(rewards[data.index_a])
    reward_b = torch.from_numpy(rewards[data.index_b])
    labels = torch.from_numpy(data.labels)
    return {"loss": float(preference_loss(reward_a, reward_b, labels)),
            "accuracy": pair_accuracy(reward_a, reward_b, labels), "pairs": len(data)}


def pair_accuracy(reward_a: torch.Tensor, reward_b: torch.Tensor, labels: torch.Tensor) -> float:
    """Share of non-tie pairs whose preferred step gets the higher reward (NaN without any)."""
    decided = (labels == LABEL_A) | (labels == LABEL_B)
    if not bool(decided.any()):
        return float("nan")
    correct = (reward_a > reward_b) == (labels == LABEL_A)
    return float(correct[decided].float().mean())


def _train_settings(cfg: DistillConfig) -> dict[str, Any]:
    return {k: getattr(cfg, k) for k in DISTILL_RULES.fixed}


def _batch_tensors(data: PreferenceData, rows: np.ndarray, use_vector: bool, device: torch.device):
    steps = np.concatenate([data.index_a[rows], data.index_b[rows]])  # (2B,) a's then b's
    frames = torch.from_numpy(data.frames[steps]).to(device)  # (2B, H, W, 3) uint8
    vectors = torch.from_numpy(data.vectors[steps]).to(device) if use_vector else None
    labels = torch.from_numpy(data.labels[rows]).to(device)
    return frames, vectors, labels


def _export(out_dir: Path, net: RewardNet, train: PreferenceData, val_metrics: dict, train_metrics: dict,
            epoch: int, cfg: DistillConfig, counts: dict, device: torch.device) -> None:
    """Write the kept checkpoint with reward statistics over the training images."""
    steps = train.used_steps()
    vectors = train.vectors[steps] if net.arch.vector_dim else None
    stats = RewardStats.of(raw_rewards(net, train.frames[steps], vectors, cfg.eval_batch_size, device))
    sources = train.sources
    save_reward_model(out_dir, net, {
        "env": sources[0].get("env") if sources else None,
        "train_view": sources[0].get("view") if sources else "main",
        "label_source": {"stores": sources, **counts},
        "training": {k: v for k, v in dataclasses.asdict(cfg).items() if not k.startswith("grid_")},
        "epoch": epoch,
        "val": val_metrics,
        "train": train_metrics,
        "reward_stats": dataclasses.asdict(stats),
        "created": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "sensei_version": __version__,
    })


def _train_epoch(net: RewardNet, optimizer: torch.optim.Optimizer, train: PreferenceData, cfg: DistillConfig,
                 epoch: int, use_vector: bool, device: torch.device, on_batch) -> dict[str, float]:
    """One pass over the training pairs in an order fixed by (seed, epoch), so a resume repeats it."""
    net.train()
    order = np.random.default_rng([cfg.seed, epoch]).permutation(len(train))
    loss_sum, correct, decided = 0.0, 0.0, 0
    for start in range(0, len(order), cfg.batch_size):
        rows = order[start:start + cfg.batch_size]
        frames, vectors, labels = _batch_tensors(train, rows, use_vector, device)
        rewards = net(frames, vectors)  # (2B,): a's then b's
        reward_a, reward_b = rewards[: len(rows)], rewards[len(rows):]
        loss = preference_loss(reward_a, reward_b, labels)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        loss_sum += float(loss.detach()) * len(rows)
        n_decided = int(((labels == LABEL_A) | (labels == LABEL_B)).sum())
        if n_decided:
            correct += pair_accuracy(reward_a.detach(), reward_b.detach(), labels) * n_decided
            decided += n_decided
        on_batch()
    return {"loss": loss_sum / len(train), "accuracy": correct / decided if decided else float("nan")}


def train_reward_model(data: PreferenceData, out_dir: str | Path, cfg: DistillConfig,
                       split: dict[str, Any] | None = None, progress: bool = True) -> TrainResult:
    """Train R_psi into ``out_dir`` (resuming what is there); keeps the best-validation checkpoint."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    clean_tmp_files(out_dir)  # the leftovers of a kill during an atomic write
    device = resolve_device(cfg.device)
    saved_split = load_split(out_dir)
    # Label stores relative to the output folder, so that a copied or moved run folder resumes.
    sources = [os.path.relpath(s["path"], out_dir.resolve()) for s in data.sources]
    if saved_split is None:
        saved_split = split or make_split(data.keys, cfg.val_fraction, cfg.seed)
        saved_split["sources"] = sources
        save_split(out_dir, saved_split)
    elif saved_split.get("sources") not in (sources, [s["path"] for s in data.sources]):
        raise SenseiError(f"{out_dir} was trained on other label stores ({saved_split.get('sources')})",
                          fix="pass the same --labels or a new --out")
    train, val, unused = apply_split(data, saved_split)
    if unused:
        warnings.warn(f"{unused} labelled pairs are newer than {out_dir / MOTIF_SPLIT_FILE} and are not used; "
                      "distill into a new --out to use them", stacklevel=2)
    if len(train) == 0 or len(val) == 0:
        raise SenseiError(f"need pairs for training and validation, got {len(train)} and {len(val)}; "
                          "annotate more pairs")
    counts = {"count": len(data), "train": len(train), "val": len(val), "unused": unused,
              "ties": int((data.labels == LABEL_TIE).sum())}

    use_vector = cfg.use_vector and data.vector_dim > 0
    arch = Architecture(input_size=data.input_size, channels_max=cfg.channels_max, pool=cfg.pool,
                        vector_dim=data.vector_dim if use_vector else 0)
    torch.manual_seed(cfg.seed)
    net = RewardNet(arch).to(device)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    history: list[dict[str, Any]] = []
    best = {"epoch": -1, "val_loss": float("inf"), "weights": None, "val": {}, "train": {}}
    state_path = out_dir / MOTIF_STATE_FILE
    if state_path.exists():
        try:
            state = verified_torch_load(state_path)
        except Exception as err:  # noqa: BLE001 - torch raises many kinds for a torn or garbled file
            raise SenseiError(f"{state_path} is unreadable ({type(err).__name__})",
                              fix=f"delete it to train {out_dir} again from epoch 0") from err
        DISTILL_RULES.check(state["settings"], _train_settings(cfg), f"{out_dir} holds a training with other settings",
                            "use a new --out, or the same settings to resume")
        net.load_state_dict(state["net"])
        optimizer.load_state_dict(state["optimizer"])
        history, best = state["history"], state["best"]
        print(f"resumed {out_dir} after epoch {len(history)} of {cfg.epochs} (best epoch {best['epoch']})", flush=True)
        if best["weights"] is not None and not _checkpoint_matches(out_dir, best["epoch"]):
            best_net = RewardNet(arch).to(device)
            best_net.load_state_dict(best["weights"])
            _export(out_dir, best_net, train, best["val"], best["train"], best["epoch"], cfg, counts, device)
    atomic_write_text(out_dir / METRICS_FILE, "".join(json.dumps(r) + "\n" for r in history))

    n_batches = -(-len(train) // cfg.batch_size)
    total = max(0, cfg.epochs - len(history)) * n_batches
    with ProgressBar(total, f"distill {out_dir.name}", enabled=progress, fields={"epoch": ""}) as bar:
        for epoch in range(len(history), cfg.epochs):
            train_metrics = _train_epoch(net, optimizer, train, cfg, epoch, use_vector, device,
                                         on_batch=bar.advance)
            val_metrics = evaluate(net, val, cfg.eval_batch_size, device)
            record = {"epoch": epoch, "train_loss": train_metrics["loss"], "train_accuracy": train_metrics["accuracy"],
                      "val_loss": val_metrics["loss"], "val_accuracy": val_metrics["accuracy"]}
            if val_metrics["loss"] < best["val_loss"]:
                best = {"epoch": epoch, "val_loss": val_metrics["loss"], "val": val_metrics, "train": train_metrics,
                        "weights": {k: v.detach().clone().cpu() for k, v in net.state_dict().items()}}
                _export(out_dir, net, train, val_metrics, train_metrics, epoch, cfg, counts, device)
            record["best_epoch"] = best["epoch"]
            history.append(record)
            state = {"net": net.state_dict(), "optimizer": optimizer.state_dict(), "history": history,
                     "best": best, "settings": _train_settings(cfg)}
            atomic_torch_save(state_path, state)
            with open(out_dir / METRICS_FILE, "a") as fh:
                fh.write(json.dumps(record) + "\n")
            bar.update(epoch=f"epoch {epoch + 1}/{cfg.epochs} val {val_metrics['loss']:.4f} "
                             f"acc {val_metrics['accuracy']:.3f}")
    return TrainResult(out_dir, best["epoch"], best["val_loss"], best["val"].get("accuracy", float("nan")),
                       len(history), history, cfg)


def _checkpoint_matches(out_dir: Path, epoch: int) -> bool:
    if not checkpoint_is_complete(out_dir):
        return False
    return json.loads((out_dir / MOTIF_METADATA_FILE).read_text()).get("epoch") == epoch
