"""PPO and RND + PPO from Stable-Baselines3 on any sensei env, in a normal sensei run folder.

The run folder has the files of a DreamerV3 run (``config.yaml``, ``run.json``,
``metrics.jsonl``, ``episodes.jsonl`` with the same keys, ``tb/``) and
``checkpoints/latest.pt``: the SB3 model (policy, optimiser, step counter) as bytes, the RND
state, the sensei counters and RNG states, written atomically at the start of a rollout
every ``run.checkpoint_every`` steps and at the end. Re-running on the folder resumes from it
(logs after the checkpoint are dropped, every env starts a fresh episode) and stops at the
same ``run.steps``. No replay is stored: these baselines learn from their rollouts only.
"""

from __future__ import annotations

import io
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from sensei import guard
from sensei.baselines.rnd import RNDReward
from sensei.config import Config, to_dict
from sensei.config.behaviors import behavior_spec
from sensei.envs.base import ContractEnv, make_env
from sensei.errors import ConfigError
from sensei.paths import EPISODES_FILE, METRICS_FILE, TB_DIR
from sensei.progress import ProgressBar
from sensei.rollout import evaluate_policy
from sensei.run import status_text
from sensei.rundir import RunFolder
from sensei.schedule import Every
from sensei.trained import checkpoint_state, restore_rng
from sensei.utils import JsonlWriter, resolve_device, seed_everything

# Model attributes not worth saving: the current observations (a resumed run resets its envs)
# and SB3's episode-info buffers (sensei logs episodes itself).
_NOT_SAVED = ["_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer"]


class SB3Env(gym.Wrapper):
    """A sensei env as SB3 expects it, logging the episode record sensei runs write.

    Observations are the contract's ``Dict(image[, vector])`` (``vector`` dropped when
    ``use_vector`` is false); the reward is the task reward of ``task`` (``reward`` = the
    env's, else ``info["task_rewards"][task]``); ``info`` keeps only ``interactions`` and, on the
    last step of an episode, ``sensei_episode``: ``length``, ``return``, ``terminated``,
    ``interactions/<name>``. Episode seeds are drawn from ``seed`` (an int or a sequence).
    """

    def __init__(self, env: ContractEnv, task: str = "reward", use_vector: bool = True,
                 seed: int | tuple[int, ...] = 0):
        super().__init__(env)
        self.task = task
        spaces = dict(env.observation_space.spaces)
        if not use_vector:
            spaces.pop("vector", None)
        self.observation_space = gym.spaces.Dict(spaces)
        if task != "reward" and task not in env.task_names:
            raise ConfigError(f"run.task={task!r} is not a task of {env.env_id or type(env).__name__} "
                              f"(tasks: {', '.join(env.task_names) or 'none'}); use run.task=reward")
        self._seeds = np.random.default_rng(seed)
        self._start_episode()

    def _start_episode(self) -> None:
        self._length, self._return = 0, 0.0
        self._counts = dict.fromkeys(self.env.interaction_names, 0)

    def _obs(self, obs: dict) -> dict:
        return {k: v for k, v in obs.items() if k in self.observation_space.spaces}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=int(self._seeds.integers(2**31)), options=options)
        self._start_episode()
        return self._obs(obs), {"interactions": info["interactions"]}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(int(action) if np.ndim(action) == 0 else action)
        if self.task != "reward":
            reward = float(info["task_rewards"][self.task])
        self._length += 1
        self._return += float(reward)
        for name, flag in info["interactions"].items():
            self._counts[name] += int(bool(flag))
        out = {"interactions": info["interactions"]}
        if terminated or truncated:
            out["sensei_episode"] = {"length": self._length, "return": self._return,
                                     "terminated": bool(terminated),
                                     **{f"interactions/{k}": v for k, v in self._counts.items()}}
        return self._obs(obs), float(reward), bool(terminated), bool(truncated), out


def _make_sb3_env(cfg: Config, index: int, resume_episodes: int) -> SB3Env:
    env = make_env(cfg.env.id, max_steps=cfg.env.max_steps, obs=cfg.env.obs, **cfg.env.kwargs)
    return SB3Env(env, cfg.run.task, cfg.baseline.use_vector, seed=(cfg.env.seed, index, resume_episodes))


class _EnvMaker:
    """Picklable constructor of env copy ``index`` (for SubprocVecEnv)."""

    def __init__(self, cfg: Config, index: int, resume_episodes: int):
        self.cfg, self.index, self.resume_episodes = cfg, index, resume_episodes

    def __call__(self) -> SB3Env:
        return _make_sb3_env(self.cfg, self.index, self.resume_episodes)


def make_vec_env(cfg: Config, resume_episodes: int = 0) -> VecEnv:
    """``env.num_envs`` copies of ``env.id`` as an SB3 vector env (subprocesses when ``env.parallel``)."""
    makers = [_EnvMaker(cfg, i, resume_episodes) for i in range(cfg.env.num_envs)]
    if cfg.env.parallel and len(makers) > 1:
        return SubprocVecEnv(makers, start_method="spawn")
    return DummyVecEnv(makers)


def _check(cfg: Config) -> None:
    b = cfg.baseline
    rollout = b.n_steps * cfg.env.num_envs
    if b.n_steps < 1 or b.batch_size < 2:
        raise ConfigError("baseline.n_steps must be >= 1 and baseline.batch_size >= 2")
    if b.batch_size > rollout:
        raise ConfigError(f"baseline.batch_size={b.batch_size} exceeds a rollout of baseline.n_steps x env.num_envs "
                          f"= {rollout} steps; lower baseline.batch_size or raise baseline.n_steps")
    if not 0.0 < b.rnd_update_proportion <= 1.0:
        raise ConfigError(f"baseline.rnd_update_proportion must lie in (0, 1], got {b.rnd_update_proportion}")


class _RunLog(BaseCallback):
    """Writes episodes.jsonl and metrics.jsonl, checkpoints at rollout starts, stops at ``run.steps``."""

    def __init__(self, trainer: BaselineTrainer, counters: dict, totals: dict, progress: ProgressBar):
        super().__init__()
        self.trainer, self.counters, self.totals, self.progress = trainer, counters, totals, progress
        cfg, start = trainer.cfg, counters["env_steps"]
        self.episode_log = JsonlWriter(trainer.folder / EPISODES_FILE)
        self.metrics_log = JsonlWriter(trainer.folder / METRICS_FILE)
        self.train_metrics: dict[str, float] = {}
        self.log, self.checkpoint = Every(cfg.run.log_every, start), Every(cfg.run.checkpoint_every, start)
        self.evaluate = Every(cfg.run.eval_every, start, anchored=True)
        self.last_log = (time.time(), start, counters["updates"])

    def _on_rollout_start(self) -> None:
        # The previous rollout has just been trained on: a consistent point to log and checkpoint.
        self.counters["updates"] = self.trainer.updates(self.model)
        self.train_metrics = {k: float(v) for k, v in self.model.logger.name_to_value.items()
                              if k.startswith("train/")}
        if self.checkpoint(self.counters["env_steps"]):
            self.trainer.save_checkpoint(self.model, self.counters, self.totals)

    def _on_step(self) -> bool:
        cfg = self.trainer.cfg
        steps = self.counters["env_steps"] = int(self.model.num_timesteps)
        self.progress.advance(self.training_env.num_envs)
        for info in self.locals["infos"]:
            record = info.get("sensei_episode")
            if record is None:
                continue
            self.counters["episodes"] += 1
            for key, value in record.items():
                if key.startswith("interactions/"):
                    self.totals[key.split("/", 1)[1]] = self.totals.get(key.split("/", 1)[1], 0) + int(value)
            self.episode_log.write({"env_steps": steps, "episode": self.counters["episodes"], **record})
        if self.evaluate(steps):
            self.write_metrics(self.trainer.evaluate(self.model, steps))
        if self.log(steps) or steps >= cfg.run.steps:
            self.write_metrics(self._interval_record(steps))
        return steps < cfg.run.steps

    def _interval_record(self, steps: int) -> dict[str, Any]:
        now = time.time()
        dt = max(now - self.last_log[0], 1e-9)
        record = {"env_steps": steps, "updates": self.counters["updates"], "episodes": self.counters["episodes"],
                  "fps": (steps - self.last_log[1]) / dt,
                  "updates_per_s": (self.counters["updates"] - self.last_log[2]) / dt,
                  **self.train_metrics, **(self.trainer.rnd.stats() if self.trainer.rnd else {}),
                  **{f"interactions_total/{k}": v for k, v in self.totals.items()}}
        self.last_log = (now, steps, self.counters["updates"])
        self.progress.update(status=status_text(record))
        return record

    def write_metrics(self, record: dict[str, Any]) -> None:
        """One metrics.jsonl record, mirrored to TensorBoard through SB3's logger."""
        self.metrics_log.write(record)
        for key, value in record.items():
            if key != "env_steps":
                self.model.logger.record(key, value)
        self.model.logger.dump(record["env_steps"])

    def close(self) -> None:
        self.episode_log.close()
        self.metrics_log.close()


class BaselineTrainer:
    """Runs a ``ppo`` or ``rnd`` baseline in a run folder; :meth:`run` resumes if possible."""

    def __init__(self, cfg: Config, run_dir: str | Path, kind: str = "train"):
        if not behavior_spec(cfg.behavior.name).model_free:
            raise ConfigError(f"behavior.name={cfg.behavior.name!r} is not a model-free (SB3) baseline")
        _check(cfg)
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.folder = RunFolder(run_dir)
        self.info, _ = self.folder.open(cfg, kind)
        self.folder.pin(cfg, self.info)
        self.rnd: RNDReward | None = None

    def updates(self, model: PPO) -> int:
        """PPO gradient steps so far (SB3 counts epochs: ``_n_updates``)."""
        minibatches = math.ceil(self.cfg.baseline.n_steps * self.cfg.env.num_envs / self.cfg.baseline.batch_size)
        return int(model._n_updates) * minibatches

    def run(self) -> dict[str, Any]:
        """Train until ``run.steps`` env steps; returns the final counters (the folder locked, SIGTERM as Ctrl-C)."""
        with guard.hold(self.run_dir), guard.sigterm_as_interrupt():
            return self._run()

    def _run(self) -> dict[str, Any]:
        cfg, b = self.cfg, self.cfg.baseline
        if cfg.agent.threads:
            torch.set_num_threads(cfg.agent.threads)
        device = resolve_device(cfg.agent.device)
        state = self.folder.read_checkpoint()
        counters = dict(state["counters"]) if state else {"env_steps": 0, "updates": 0, "episodes": 0}
        totals = dict(state["totals"]) if state else {}
        if state is None:
            seed_everything(cfg.run.seed)
            self.folder.drop_after(None)  # the logs of a run killed before its first checkpoint
        elif counters["env_steps"] >= cfg.run.steps:
            return counters
        venv = make_vec_env(cfg, resume_episodes=counters["episodes"])
        if cfg.behavior.name == "rnd":
            venv = self.rnd = RNDReward(venv, b, train_every=b.n_steps, seed=cfg.run.seed, device=device)
        if state is None:
            model = PPO("MultiInputPolicy", venv, n_steps=b.n_steps, batch_size=b.batch_size, n_epochs=b.n_epochs,
                        learning_rate=b.learning_rate, gamma=b.gamma, gae_lambda=b.gae_lambda,
                        clip_range=b.clip_range, ent_coef=b.ent_coef, vf_coef=b.vf_coef,
                        max_grad_norm=b.max_grad_norm, seed=cfg.run.seed, device=device, verbose=0,
                        policy_kwargs={"features_extractor_kwargs": {"cnn_output_dim": b.cnn_features}})
        else:
            model = PPO.load(io.BytesIO(state["sb3"]), env=venv, device=device)
            if self.rnd is not None:
                self.rnd.load_state_dict(state["rnd"])
            restore_rng(state)
            self.folder.drop_after(state)
        model.set_logger(configure(str(self.run_dir / TB_DIR), ["tensorboard"]))
        progress = ProgressBar(cfg.run.steps, f"{cfg.behavior.name} {cfg.env.id}", done=counters["env_steps"],
                               enabled=cfg.run.progress, fields={"status": ""})
        if state is not None:
            progress.print(f"resumed {self.run_dir} at step {counters['env_steps']} "
                           f"({counters['updates']} updates, {counters['episodes']} episodes)")
        callback = _RunLog(self, counters, totals, progress)
        try:
            model.learn(total_timesteps=cfg.run.steps - counters["env_steps"], callback=callback,
                        log_interval=None, reset_num_timesteps=False)
            counters["updates"] = self.updates(model)
        except KeyboardInterrupt:
            self.save_checkpoint(model, counters, totals)
            raise
        finally:
            progress.close()
            callback.close()
            model.logger.close()
            venv.close()
        self.save_checkpoint(model, counters, totals)
        return counters

    def evaluate(self, model: PPO, steps: int) -> dict[str, Any]:
        """``run.eval_episodes`` episodes with the deterministic policy on a fresh env copy (its episode
        seeds drawn from ``(env.seed, run.eval_seed)``)."""
        cfg = self.cfg
        env = _make_sb3_env(cfg, index=cfg.run.eval_seed, resume_episodes=0)
        try:
            return {"env_steps": steps, **evaluate_policy(env, model, cfg.run.eval_episodes)}
        finally:
            env.close()

    def save_checkpoint(self, model: PPO, counters: dict, totals: dict) -> None:
        """Write the run's latest checkpoint atomically (SB3 model bytes + sensei counters + RNG)."""
        buf = io.BytesIO()
        model.save(buf, exclude=_NOT_SAVED)
        model_state = {"sb3": buf.getvalue(), "rnd": self.rnd.state_dict() if self.rnd else None}
        state = checkpoint_state(to_dict(self.cfg), model_state, counters, totals)
        self.folder.write_checkpoint(state, keep_previous=False)  # a baseline's folder keeps one checkpoint
