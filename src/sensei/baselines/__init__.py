"""Model-free baselines from Stable-Baselines3: ``ppo`` and ``rnd`` (RND on PPO), in sensei run folders.

They need ``pip install 'sensei[baselines]'`` (stable-baselines3); this package face stays
import-light so that the CLI can name the methods without importing SB3.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sensei.errors import SenseiError


def train_baseline(cfg, run_dir: str | Path, kind: str = "train") -> dict[str, Any]:
    """Train ``cfg.behavior.name`` (ppo | rnd) in ``run_dir`` until ``run.steps``; resumes; returns the counters."""
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as err:
        raise SenseiError(f"the {cfg.behavior.name} baseline needs stable-baselines3: "
                          "pip install 'sensei[baselines]'") from err
    from sensei.baselines.sb3 import BaselineTrainer

    return BaselineTrainer(cfg, run_dir, kind).run()
