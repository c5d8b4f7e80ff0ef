"""What the loop keeps of each env step: the :class:`Transition` the replay stores and the running
:class:`EpisodeStats` of every env's episode (R_psi's r_sem of each step: :class:`sensei.trained.FrameScorer`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sensei.data import chunks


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
