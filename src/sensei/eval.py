"""``sensei eval RUN``: run a trained run's saved policy for N episodes, record videos and the returns.

Writes ``RUN/eval/<policy>/eval.json`` (returns, lengths, interaction counts per episode and
their means) and, with ``--video``, ``episode_<k>.mp4`` (``.gif`` without imageio-ffmpeg): the
annotation frame of every step with r_sem, r_dis and the task reward plotted under it and
the steps where an interaction happened marked.

r_sem is R_psi's score of the live frame when the run has a reward model (``motif.checkpoint``),
else the world model's r_sem head where it has one; r_dis is the ensemble disagreement of the
transition the agent takes (runs with an ensemble). A series a run cannot compute is left out.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sensei import paths
from sensei.agent import Agent
from sensei.errors import SenseiError
from sensei.policy import WHICH, Policy
from sensei.report.video import frames_with_curves, write_video
from sensei.rollout import Watcher, play
from sensei.trained import FrameScorer, agent_from
from sensei.utils import atomic_write_text


class SeriesWatcher(Watcher):
    """Records an episode for its video: the frames, per-step series (reward, r_sem, r_dis) and interaction
    flags, one value per frame (the last observation is filtered once more for it)."""

    final_filter = True

    def __init__(self, agent: Agent, interaction_names: list[str], scorer: FrameScorer):
        self.agent, self.scorer, self.names = agent, scorer, interaction_names
        self.frames: list[np.ndarray] = []
        self.series: dict[str, list[float]] = {"reward": [0.0]}
        self.flags: dict[str, list[bool]] = {name: [False] for name in interaction_names}
        self.next_r_dis = np.nan

    def _semantic(self, state: dict[str, Any], info: dict[str, Any], obs: dict[str, Any]) -> None:
        wm = self.agent.world_model
        if self.scorer.score is not None:
            self.series.setdefault("r_sem", []).append(self.scorer([obs], [info])[0])
        elif "r_sem" in wm.heads:
            feat = wm.feat(state["deter"], state["stoch"])
            self.series.setdefault("r_sem", []).append(float(wm.predict("r_sem", feat)[0]))

    def start(self, obs: dict[str, Any], info: dict[str, Any]) -> None:
        self.frames.append(info["frames"]["main"])

    @torch.no_grad()
    def acted(self, obs: dict[str, Any], info: dict[str, Any], state: Any) -> None:
        self._semantic(state, info, obs)
        if self.agent.ensemble is not None:
            # Transition into the current step from (h, z) before it and the action that led here.
            self.series.setdefault("r_dis", []).append(self.next_r_dis)
            self.next_r_dis = float(self.agent.disagreement(state["deter"], state["stoch"], state["action"])[0])

    def stepped(self, reward: float, info: dict[str, Any]) -> None:
        self.frames.append(info["frames"]["main"])
        self.series["reward"].append(reward)
        for name, flag in info["interactions"].items():
            self.flags[name].append(bool(flag))

    @torch.no_grad()
    def end(self, obs: dict[str, Any], info: dict[str, Any], state: Any) -> None:
        self._semantic(state, info, obs)
        if self.agent.ensemble is not None:
            self.series.setdefault("r_dis", []).append(self.next_r_dis)

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(frames, series, flags) as arrays."""
        return (np.stack(self.frames), {k: np.asarray(v, np.float32) for k, v in self.series.items()},
                {k: np.asarray(v, bool) for k, v in self.flags.items()})


def evaluate(run_dir: str | os.PathLike, episodes: int = 1, policy: str = "task", video: bool = False,
             out_dir: str | os.PathLike | None = None, seed: int | None = None, fps: float = 8.0) -> dict[str, Any]:
    """Run ``episodes`` episodes of the saved ``policy`` (``task``: its mode; ``explore``: sampled), the first
    with ``seed`` (default: the run's ``run.eval_seed``, as the loop's evaluation); writes eval.json (and
    videos) and returns its content. The sampled actions draw from torch's generator seeded with ``seed``
    (forked: the caller's stream is left as it was), so the same call writes the same eval.json in any process."""
    if policy not in WHICH:
        raise SenseiError(f"--policy must be one of {', '.join(WHICH)}, got {policy!r}")
    with torch.random.fork_rng(devices=[]):
        return _evaluate(Path(run_dir), episodes, policy, video, out_dir, seed, fps)


def _evaluate(run_dir: Path, episodes: int, policy: str, video: bool, out_dir: str | os.PathLike | None,
              seed: int | None, fps: float) -> dict[str, Any]:
    out_dir = Path(out_dir) if out_dir is not None else run_dir / paths.EVAL_DIR / policy
    trained = agent_from(run_dir)
    agent, cfg = trained.agent, trained.cfg
    seed = cfg.run.eval_seed if seed is None else seed
    actor = Policy(agent, cfg, policy)
    deterministic = policy == "task"
    env = trained.make_env()
    records = []
    torch.manual_seed(seed)
    try:
        scorer = FrameScorer.for_config(cfg)
        for k in range(episodes):
            watcher = SeriesWatcher(agent, env.interaction_names, scorer)
            episode = play(env, actor, seed + k, deterministic, watcher)
            frames, series, flags = watcher.arrays()
            record = {"episode": k, "seed": seed + k, "return": episode.ret, "length": episode.length,
                      "terminated": episode.terminated, "interactions": {n: int(v.sum()) for n, v in flags.items()}}
            for name, values in series.items():
                if name != "reward":
                    record[f"{name}_mean"] = float(np.nanmean(values)) if np.isfinite(values).any() else None
            if video:
                curves = {"task reward": series["reward"], **{n: v for n, v in series.items() if n != "reward"}}
                marked = frames_with_curves(frames, curves, marks=flags)
                record["video"] = write_video(marked, out_dir / f"episode_{k:03d}.mp4", fps=fps).name
            records.append(record)
    finally:
        env.close()
    names = sorted({n for r in records for n in r["interactions"]})
    summary = {"run": str(run_dir), "policy": policy, "episodes": records,
               "return_mean": float(np.mean([r["return"] for r in records])),
               "return_std": float(np.std([r["return"] for r in records])),
               "length_mean": float(np.mean([r["length"] for r in records])),
               "interactions_mean": {n: float(np.mean([r["interactions"][n] for r in records])) for n in names}}
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / paths.EVAL_FILE, json.dumps(summary, indent=1))
    return summary
