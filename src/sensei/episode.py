"""What the loop keeps of each env step: the :class:`Transition` the replay stores, the running
:class:`EpisodeStats` of every env's episode, and the R_psi :class:`FrameScorer` giving each step its r_sem."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensei.data import chunks
from sensei.utils import resolve_device
from sensei.variants import reward_options


@dataclass
class Transition:
    """One env step as stored: the observation reached and the action that led to it (zeros, reward 0
    and ``is_first`` on a reset), with the env's info and R_psi's score of the frame (None without R_psi)."""

    obs: dict[str, np.ndarray]
    info: dict[str, Any]
    action: np.ndarray
    reward: float = 0.0
    is_first: bool = False
    is_last: bool = False
    is_terminal: bool = False
    r_sem: float | None = None


class EpisodeStats:
    """The running statistics of one env's current episode (id, length, return, r_sem, interactions)."""

    def __init__(self, interaction_names, task: str = "reward"):
        self.id = chunks.new_episode_id()
        self.task = task  # the return sums the env's reward ("reward") or info["task_rewards"][task]
        self.length = 0
        self.ret = 0.0
        self.r_sem = 0.0
        self.counts = {name: 0 for name in interaction_names}

    def add(self, t: Transition) -> dict[str, Any]:
        """Count ``t`` into the episode; returns the replay's step for it (layout in sensei.data.chunks)."""
        info = t.info
        step: dict[str, Any] = {
            "image": t.obs["image"], "action": np.asarray(t.action, np.float32),
            "reward": np.float32(t.reward), "is_first": t.is_first, "is_last": t.is_last,
            "is_terminal": t.is_terminal, "episode": np.int64(self.id), "step": np.int32(self.length),
            "oracle_score": np.float32(info["oracle_score"]),
            "interactions": info["interactions"], "oracle": info["oracle"],
            "task_rewards": info.get("task_rewards", {}), "frames": info["frames"],
        }
        for key in ("vector", "cells"):  # cells: symbolic observations (env.obs=symbolic)
            if key in t.obs:
                step[key] = t.obs[key]
        if "state" in info:  # a simulator state the env can re-render frames from
            step["state"] = np.asarray(info["state"])
        if t.r_sem is not None:
            step["r_sem"] = np.float32(t.r_sem)
            self.r_sem += t.r_sem
        if not t.is_first:
            self.length += 1
            self.ret += t.reward if self.task == "reward" else float(info["task_rewards"][self.task])
        for name, flag in info["interactions"].items():
            self.counts[name] += int(bool(flag))
        return step

    def record(self, env_steps: int, terminated: bool) -> dict[str, Any]:
        """The episodes.jsonl row of the finished episode."""
        return {"env_steps": env_steps, "episode": self.id, "length": self.length, "return": self.ret,
                "r_sem": self.r_sem, "terminated": bool(terminated),
                **{f"interactions/{k}": v for k, v in self.counts.items()}}


class FrameScorer:
    """r_sem of env frames: R_psi (``motif.checkpoint``, or a given ``score(frames, vectors)``) on the
    annotation frame it was trained on, one batched call for all envs."""

    def __init__(self, score: Callable[[np.ndarray, np.ndarray | None], np.ndarray] | None, view: str = "main",
                 reference_spread: float | None = None):
        self.score, self.view = score, view
        # R_psi's std on its training data in the units the replay stores (the switch's early phase)
        self.reference_spread = reference_spread

    @classmethod
    def for_config(cls, cfg, resolved) -> FrameScorer:
        """R_psi of ``cfg.motif.checkpoint`` scoring as the run's variant says (``resolved``: the config with
        its variant resolved); one that scores nothing without a checkpoint."""
        if not cfg.motif.checkpoint:
            return cls(None)
        from sensei.motif.model import check_env, load_reward_model  # torch: only a run with R_psi loads it

        model = load_reward_model(cfg.motif.checkpoint, device=resolve_device(cfg.agent.device))
        check_env(model, cfg.env.id, cfg.motif.allow_env_mismatch)
        options = reward_options(resolved)
        return cls(lambda frames, vector: model.score(frames, vector, **options),
                   view=model.metadata.get("train_view", "main"),
                   reference_spread=1.0 if options["normalize"] else float(model.stats.std))

    def __call__(self, obs_list: list[dict], infos: list[dict]) -> list[float | None]:
        """r_sem of each env's current frame (None without R_psi)."""
        if self.score is None:
            return [None] * len(infos)
        frames = np.stack([info["frames"][self.view] for info in infos])
        vector = np.stack([obs["vector"] for obs in obs_list]) if "vector" in obs_list[0] else None
        return [float(r) for r in self.score(frames, vector)]
