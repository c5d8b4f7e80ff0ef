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
from sensei.config import Config, read_config
from sensei.errors import SenseiError
from sensei.motif import load_reward_model
from sensei.report.video import frames_with_curves, write_video
from sensei.rundir import RunFolder
from sensei.utils import atomic_write_text
from sensei.variants import reward_options

#: ``--policy`` -> the Agent's acting mode: the task policy's mode (as the loop's evaluation), or
#: the exploration policy sampled as during exploration.
POLICY_MODES = {"task": "eval", "explore": "explore"}
EVAL_SEED = 10_000  # the loop's evaluation episodes use the same seeds


def load_agent(run_dir: str | os.PathLike, cfg: Config | None = None):
    """The agent of a run folder, with the weights of its latest readable checkpoint (latest.pt, else
    previous.pt with a warning); returns (agent, env, cfg).

    ``env`` is a fresh env of the run's config (the caller closes it).
    """
    from sensei.agent import Agent
    from sensei.envs.base import make_env

    folder = RunFolder(run_dir)
    cfg_given = cfg
    if cfg is None:
        if not (folder / paths.CONFIG_FILE).exists():
            raise SenseiError(f"{run_dir} is not a run folder (no {paths.CONFIG_FILE})",
                              fix="pass the folder of a train/explore run")
        cfg = read_config(folder / paths.CONFIG_FILE)
    state = folder.read_checkpoint()
    if state is None:
        raise SenseiError(f"{run_dir} has no checkpoint yet ({folder.latest})",
                          fix="train it first (re-running resumes)")
    env = make_env(cfg.env.id, max_steps=cfg.env.max_steps, obs=cfg.env.obs, **cfg.env.kwargs)
    try:
        agent = Agent(env.observation_space, env.action_space, cfg)
        try:
            agent.load_checkpoint_state(state["agent"])
        except SenseiError as err:  # the agent's own words name no file
            checkpoint = state.get("file", folder.latest)
            raise SenseiError(f"{checkpoint} does not match the config it is loaded with "
                              f"({folder / paths.CONFIG_FILE if cfg_given is None else 'the config passed'}): "
                              f"{err.problem}",
                              fix="put back the config.yaml the run was trained with (the checkpoint keeps a copy: "
                                  "sensei.load_policy reads it), or move that checkpoint aside if it came from "
                                  "another run") from err
    except BaseException:
        env.close()
        raise
    return agent, env, cfg


def _scorer(cfg: Config, device):
    """R_psi's score of one frame (and vector), or None when the run has no reward model."""
    if not cfg.motif.checkpoint:
        return None

    model = load_reward_model(cfg.motif.checkpoint, device=device)
    view = model.metadata.get("train_view", "main")
    options = reward_options(cfg)

    def score(info: dict, obs: dict) -> float:
        vector = obs["vector"][None] if "vector" in obs else None
        return float(model.score(info["frames"][view][None], vector, **options)[0])

    return score


@torch.no_grad()
def run_episode(agent, env, codec, seed: int, mode: str, scorer=None) -> dict[str, Any]:
    """One episode: the frames, per-step series (reward, r_sem, r_dis) and interaction flags."""
    from sensei.envs.vector import stack_obs

    obs, info = env.reset(seed=seed)
    state = agent.initial_state(1)
    first = np.ones(1, bool)
    frames = [info["frames"]["main"]]
    series: dict[str, list[float]] = {"reward": [0.0]}
    flags: dict[str, list[bool]] = {name: [False] for name in env.interaction_names}
    wm = agent.world_model

    def semantic(state: dict, info: dict, obs: dict) -> None:
        if scorer is not None:
            series.setdefault("r_sem", []).append(scorer(info, obs))
        elif "r_sem" in wm.heads:
            feat = wm.feat(state["deter"], state["stoch"])
            series.setdefault("r_sem", []).append(float(wm.predict("r_sem", feat)[0]))

    done = False
    ret, length = 0.0, 0
    next_r_dis = np.nan
    while not done:
        action, state = agent.act(stack_obs([obs]), first, state, mode=mode)
        semantic(state, info, obs)
        if agent.ensemble is not None:
            # Transition into the current step from (h, z) before it and the action that led here.
            series.setdefault("r_dis", []).append(next_r_dis)
            next_r_dis = float(agent.disagreement(state["deter"], state["stoch"], state["action"])[0])
        obs, reward, terminated, truncated, info = env.step(codec.to_env(action[0]))
        first = np.zeros(1, bool)
        ret += float(reward)
        length += 1
        done = bool(terminated or truncated)
        frames.append(info["frames"]["main"])
        series["reward"].append(float(reward))
        for name, flag in info["interactions"].items():
            flags[name].append(bool(flag))
    # The last observation is filtered once more, so every series has one value per frame.
    _, state = agent.act(stack_obs([obs]), first, state, mode=mode)
    semantic(state, info, obs)
    if agent.ensemble is not None:
        series.setdefault("r_dis", []).append(next_r_dis)
    return {"frames": np.stack(frames), "series": {k: np.asarray(v, np.float32) for k, v in series.items()},
            "flags": {k: np.asarray(v, bool) for k, v in flags.items()}, "return": ret, "length": length,
            "terminated": bool(terminated)}


def evaluate(run_dir: str | os.PathLike, episodes: int = 1, policy: str = "task", video: bool = False,
             out_dir: str | os.PathLike | None = None, seed: int = EVAL_SEED, fps: float = 8.0) -> dict[str, Any]:
    """Run ``episodes`` episodes of the saved ``policy``; writes eval.json (and videos) and returns its content."""
    from sensei.envs.codec import ActionCodec

    if policy not in POLICY_MODES:
        raise SenseiError(f"--policy must be one of {', '.join(POLICY_MODES)}, got {policy!r}")
    run_dir = Path(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else run_dir / paths.EVAL_DIR / policy
    agent, env, cfg = load_agent(run_dir)
    records = []
    try:
        codec = ActionCodec(env.action_space)
        scorer = _scorer(cfg, agent.device)
        for k in range(episodes):
            result = run_episode(agent, env, codec, seed + k, POLICY_MODES[policy], scorer)
            record = {"episode": k, "seed": seed + k, "return": result["return"], "length": result["length"],
                      "terminated": result["terminated"],
                      "interactions": {n: int(v.sum()) for n, v in result["flags"].items()}}
            for name, values in result["series"].items():
                if name != "reward":
                    record[f"{name}_mean"] = float(np.nanmean(values)) if np.isfinite(values).any() else None
            if video:
                curves = {"task reward": result["series"]["reward"],
                          **{n: v for n, v in result["series"].items() if n != "reward"}}
                frames = frames_with_curves(result["frames"], curves, marks=result["flags"])
                record["video"] = write_video(frames, out_dir / f"episode_{k:03d}.mp4", fps=fps).name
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
