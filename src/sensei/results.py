"""What each phase returns: one dataclass per kind of phase, importable from any layer (imports nothing).

    collect / train / explore / finetune   -> RunResult
    annotate                               -> AnnotateResult
    distill                                -> TrainResult (the R_psi folder)
    reannotate                             -> ReannotateResult
    pipeline / demo                        -> PipelineResult
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sensei.config import DistillConfig


@dataclass
class RunResult:
    """What a training-type phase (collect / train / explore / finetune) leaves: its folder and counters."""

    run_dir: Path
    env_steps: int
    updates: int
    episodes: int


@dataclass
class AnnotateResult:
    """The state of an annotation job after a call: pairs by status, requests and money spent."""

    store: Path
    done: int
    invalid: int
    pending: int
    sent: int
    failed: int
    spent: float


@dataclass
class TrainResult:
    """A trained R_psi folder (``sensei distill``): the best epoch, its validation loss and accuracy."""

    out_dir: Path
    best_epoch: int
    val_loss: float
    val_accuracy: float
    epochs_done: int
    history: list[dict[str, Any]]
    config: DistillConfig


@dataclass
class ReannotateResult:
    """Generation 2: the run folder (explored further) and the new R_psi."""

    run_dir: Path
    motif_dir: Path


@dataclass
class PipelineResult:
    """A finished pipeline: its folder, the report, the run folders per method."""

    root: Path
    report: Path
    explore: dict[str, list[Path]] = field(default_factory=dict)
    finetune: dict[str, list[Path]] = field(default_factory=dict)
    seconds: float = 0.0


__all__ = ["AnnotateResult", "PipelineResult", "ReannotateResult", "RunResult", "TrainResult"]
