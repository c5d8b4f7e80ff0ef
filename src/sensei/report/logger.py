"""Where a run's scalars and pictures go: TensorBoard, Weights & Biases, or both (``run.logger``).

W&B keeps its run id in ``RUN/wandb.json``, so a resumed run continues the same W&B run;
the resolved config is attached to it. Offline (``WANDB_MODE=offline``) it writes under
``RUN/wandb/`` only, to sync later with ``wandb sync``. W&B needs ``pip install 'sensei[wandb]'``.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from sensei.config import RunConfig
from sensei.errors import ConfigError
from sensei.paths import TB_DIR, WANDB_ID_FILE
from sensei.utils import atomic_write_text


class RunLogger:
    """``add_scalar`` / ``add_image`` / ``close`` over the configured backends (SummaryWriter-like)."""

    def __init__(self, run_dir: str | Path, run: RunConfig, purge_step: int | None = None,
                 config: dict[str, Any] | None = None):
        """``run``: the run section (``run.logger``, ``run.wandb_project``); ``purge_step``: TensorBoard hides the
        events a resumed run logged after its checkpoint; ``config``: the run's config as a dict (``to_dict``),
        given to W&B (needed only with ``run.logger`` wandb or both)."""
        run_dir = Path(run_dir)
        self._tb = _tensorboard(run_dir / TB_DIR, purge_step) if run.logger in ("tensorboard", "both") else None
        self._wandb = _wandb_run(run_dir, run, config or {}) if run.logger in ("wandb", "both") else None
        self._pending: dict[str, Any] = {}
        self._pending_step: int | None = None

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        """One scalar at env step ``step``."""
        if self._tb is not None:
            self._tb.add_scalar(tag, value, step)
        if self._wandb is not None:
            self._queue(step)[tag] = float(value)

    def add_image(self, tag: str, image: np.ndarray, step: int, dataformats: str = "HWC") -> None:
        """One uint8 image (H, W, 3) at env step ``step``."""
        if self._tb is not None:
            self._tb.add_image(tag, image, step, dataformats=dataformats)
        if self._wandb is not None:
            import wandb

            self._queue(step)[tag] = wandb.Image(np.asarray(image))

    def _queue(self, step: int) -> dict[str, Any]:
        # W&B gets one history row per env step with every value logged at it.
        if self._pending_step is not None and step != self._pending_step:
            self._flush()
        self._pending_step = step
        return self._pending

    def _flush(self) -> None:
        if self._pending:
            self._wandb.log({"env_steps": self._pending_step, **self._pending})
        self._pending = {}

    def close(self) -> None:
        """Write what is buffered and close every backend."""
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._flush()
            self._wandb.finish()
            self._wandb = None


def _tensorboard(path: Path, purge_step: int | None = None):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a core dependency; a broken install still trains
        return None
    return SummaryWriter(str(path), purge_step=purge_step)


def _wandb_run(run_dir: Path, cfg: RunConfig, config: dict[str, Any]):
    try:
        import wandb
    except ImportError as err:
        raise ConfigError(f"run.logger={cfg.logger} needs Weights & Biases: pip install 'sensei[wandb]' "
                          "(or run.logger=tensorboard)") from err
    id_path = run_dir / WANDB_ID_FILE
    if id_path.exists():
        run_id = json.loads(id_path.read_text())["id"]
    else:
        run_id = uuid.uuid4().hex[:12]
        atomic_write_text(id_path, json.dumps({"id": run_id, "project": cfg.wandb_project}))
    run = wandb.init(project=cfg.wandb_project, id=run_id, resume="allow", name=run_dir.name,
                     dir=str(run_dir), config=config)
    run.define_metric("env_steps")
    run.define_metric("*", step_metric="env_steps")
    return run
