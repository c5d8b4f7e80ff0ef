"""The loop: act in parallel envs, store every step, train at ``train_ratio``, log, checkpoint, resume.

A run folder holds::

    config.yaml          the resolved config (a resumed run must match it, except run.steps)
    run.json             what kind of run this is (train / collect = initial dataset D_init)
    replay/              the steps, as chunk files (sensei.data.chunks)
    checkpoints/latest.pt  agent + optimisers + normalisers + counters + RNG, written atomically
    metrics.jsonl        one record per log interval; episodes.jsonl one per finished episode
    tb/                  TensorBoard events (wandb/ + wandb.json with run.logger=wandb)

Re-running the same command on the same folder continues from ``checkpoints/latest.pt``. Steps
written to the replay after that checkpoint are kept (they are real data), the counters restart
from the checkpoint, and every env starts a fresh episode in a new stream.
"""

from __future__ import annotations

import json
import random
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from sensei import paths
from sensei.agent.behaviors import behavior_spec, resolve_variant, reward_sources
from sensei.config import (TRAINING_SECTIONS, Config, changed_keys, describe_changes, read_config, save_config,
                           to_dict)
from sensei.data import chunks
from sensei.data.replay import Replay
from sensei.envs.base import env_factory
from sensei.envs.vector import VectorEnv, stack_obs
from sensei.errors import ConfigError, SenseiError
from sensei.progress import ProgressBar
from sensei.report.logger import RunLogger
from sensei.utils import (JsonlWriter, atomic_save, atomic_write_text, clean_tmp_files, resolve_device,
                          seed_everything, truncate_jsonl)

CHECKPOINT = paths.CHECKPOINT_FILE
# Keys that may differ between the saved config of a run and the command resuming it.
RESUMABLE_CHANGES = {"run.steps", "run.progress", "run.log_every", "run.checkpoint_every",
                     "run.eval_every", "run.report_every", "run.logger", "agent.threads", "agent.device",
                     "motif.checkpoint"}  # generation 2 swaps the reward model and continues


def prepare_run_dir(run_dir: str | Path, cfg: Config, kind: str = "train",
                    init_from: str | Path | None = None, replay_sources: tuple = ()) -> dict[str, Any]:
    """Create or reopen a run folder (a reopened one must have the same config); returns run.json."""
    run_dir = Path(run_dir)
    saved_path = run_dir / paths.CONFIG_FILE
    if saved_path.exists():
        saved = read_config(saved_path)
        changed = changed_keys(saved, cfg, sections=TRAINING_SECTIONS, allowed=RESUMABLE_CHANGES)
        if changed:
            raise ConfigError(
                f"{run_dir} was started with another config ({describe_changes(saved, cfg, changed)}); resume "
                f"with the same settings or choose a new --run-dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    clean_tmp_files(run_dir)
    save_config(cfg, saved_path)
    info_path = run_dir / paths.RUN_INFO_FILE
    if not info_path.exists():
        atomic_write_text(info_path, json.dumps({
            "kind": kind, "env": cfg.env.id, "behavior": cfg.behavior.name,
            "initial_dataset": bool(cfg.run.initial_dataset),
            "init_from": str(init_from) if init_from else None,
            "replay_sources": [str(p) for p in replay_sources],
            "created": time.strftime("%Y-%m-%dT%H:%M:%S")}, indent=1))
    return json.loads(info_path.read_text())


class ActionCodec:
    """The one conversion from the policy's normalised actions (what the replay stores) to env units.

    Policy actions are one-hot vectors for Discrete spaces and [-1, 1] vectors for Box spaces,
    mapped linearly onto [low, high] (dimensions without finite bounds stay in [-1, 1]).
    """

    def __init__(self, space: gym.Space):
        if isinstance(space, gym.spaces.Discrete):
            self.discrete, self.dim = True, int(space.n)
        elif isinstance(space, gym.spaces.Box):
            self.discrete, self.dim = False, int(np.prod(space.shape))
            low, high = space.low.flatten().astype(np.float64), space.high.flatten().astype(np.float64)
            bounded = np.isfinite(low) & np.isfinite(high)
            self.low, self.high = np.where(bounded, low, -1.0), np.where(bounded, high, 1.0)
            self.shape, self.dtype = space.shape, space.dtype
        else:
            raise SenseiError(f"action space {space} is not supported (Discrete or Box only)")

    def random(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` uniformly random policy actions (N, A) float32."""
        if self.discrete:
            return np.eye(self.dim, dtype=np.float32)[rng.integers(0, self.dim, n)]
        return rng.uniform(-1.0, 1.0, (n, self.dim)).astype(np.float32)

    def to_env(self, vec: np.ndarray):
        """One policy action (A,) -> the env's action."""
        if self.discrete:
            return int(np.argmax(vec))
        unit = (np.clip(vec, -1.0, 1.0) + 1.0) / 2.0
        return (self.low + unit * (self.high - self.low)).reshape(self.shape).astype(self.dtype)


class _Episode:
    """Running statistics of one env's current episode."""

    def __init__(self, interaction_names):
        self.id = chunks.new_episode_id()
        self.length = 0
        self.ret = 0.0
        self.r_sem = 0.0
        self.counts = {name: 0 for name in interaction_names}


class Trainer:
    """Runs one training (or collection) job in a run folder; :meth:`run` resumes if possible."""

    def __init__(self, cfg: Config, run_dir: str | Path, kind: str = "train",
                 scorer: Callable[[np.ndarray, np.ndarray | None], np.ndarray] | None = None,
                 init_from: str | Path | None = None, replay_sources: tuple = ()):
        """``init_from``: a run folder whose world model initialises this run's (finetuning);
        ``replay_sources``: run folders whose replay is sampled too. Both are kept in run.json."""
        if scorer is None and not cfg.motif.checkpoint and behavior_spec(cfg.behavior.name).needs_motif:
            raise ConfigError(f"behavior {cfg.behavior.name!r} needs a semantic reward model: "
                              "motif.checkpoint=FOLDER (written by `sensei distill`)")
        cfg = resolve_variant(cfg)
        self.info = prepare_run_dir(run_dir, cfg, kind, init_from, replay_sources)
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.sem_view = "main"  # the annotation frame R_psi scores
        self.scorer = scorer if scorer is not None else self._load_scorer()

    def _load_scorer(self):
        if not self.cfg.motif.checkpoint:
            return None
        from sensei.motif import load_reward_model

        model = load_reward_model(self.cfg.motif.checkpoint, device=resolve_device(self.cfg.agent.device))
        self.sem_view = model.metadata.get("train_view", "main")
        normalize, clip = self.cfg.motif.normalize, self.cfg.motif.clip
        return lambda frames, vector: model.score(frames, vector, normalize=normalize, clip=clip)

    def _score(self, obs_list: list[dict], infos: list[dict]) -> list[float | None]:
        """r_sem of each env's current frame, in one batched call of R_psi (None without one)."""
        if self.scorer is None:
            return [None] * len(infos)
        frames = np.stack([info["frames"][self.sem_view] for info in infos])
        vector = np.stack([obs["vector"] for obs in obs_list]) if "vector" in obs_list[0] else None
        return [float(r) for r in self.scorer(frames, vector)]

    # ------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Train until ``run.steps`` env steps; returns the final counters."""
        cfg = self.cfg
        if cfg.agent.threads:
            torch.set_num_threads(cfg.agent.threads)
        seed_everything(cfg.run.seed)
        factories = [env_factory(cfg.env.id, seed=cfg.env.seed + 1000 * i, max_steps=cfg.env.max_steps,
                                 **cfg.env.kwargs) for i in range(cfg.env.num_envs)]
        envs = VectorEnv(factories, parallel=cfg.env.parallel)
        try:
            return self._loop(envs)
        finally:
            envs.close()

    def _loop(self, envs: VectorEnv) -> dict[str, Any]:
        from sensei.agent import Agent

        cfg = self.cfg
        codec = ActionCodec(envs.action_space)
        agent = Agent(envs.observation_space, envs.action_space, cfg)
        replay = Replay(self.run_dir, cfg.replay, seed=cfg.run.seed, task=cfg.run.task,
                        sources=tuple(self.info.get("replay_sources") or ()))
        rng = np.random.default_rng(cfg.run.seed)
        counters = {"env_steps": 0, "updates": 0, "episodes": 0}
        totals: dict[str, int] = defaultdict(int)
        resumed = self._load_checkpoint(agent, replay, counters, totals)
        if resumed:
            rng = np.random.default_rng([cfg.run.seed, counters["env_steps"]])
            for name in (paths.METRICS_FILE, paths.EPISODES_FILE):
                truncate_jsonl(self.run_dir / name, "env_steps", counters["env_steps"])
        elif self.info.get("init_from"):
            load_world_model(agent, self.info["init_from"])

        metrics_log = JsonlWriter(self.run_dir / paths.METRICS_FILE)
        episode_log = JsonlWriter(self.run_dir / paths.EPISODES_FILE)
        tb = RunLogger(self.run_dir, cfg)
        streams = [chunks.new_stream_id(i) for i in range(envs.num)]
        episodes = [_Episode(envs.interaction_names) for _ in range(envs.num)]
        zero_action = np.zeros(codec.dim, np.float32)
        obs_list = []
        for i in range(envs.num):
            obs, info = envs.reset_one(i, seed=cfg.env.seed + 1000 * i + counters["episodes"])
            obs_list.append(obs)
            self._store(replay, streams[i], episodes[i], obs, zero_action, 0.0, True, False, False, info,
                        self._score([obs], [info])[0])
        is_first = np.ones(envs.num, bool)
        policy_state = agent.initial_state(envs.num)
        batch_steps = cfg.agent.batch_size * cfg.agent.batch_length
        train_sums: dict[str, float] = defaultdict(float)
        train_count = 0
        last_log = (time.time(), counters["env_steps"], counters["updates"])
        next_log = counters["env_steps"] + cfg.run.log_every
        next_ckpt = counters["env_steps"] + cfg.run.checkpoint_every
        next_eval = counters["env_steps"] + cfg.run.eval_every if cfg.run.eval_every else None
        next_report = counters["env_steps"] + cfg.run.report_every if cfg.run.report_every else None
        progress = ProgressBar(cfg.run.steps, f"{cfg.behavior.name} {cfg.env.id}", done=counters["env_steps"],
                               enabled=cfg.run.progress, fields={"status": ""})
        if resumed:
            progress.print(f"resumed {self.run_dir} at step {counters['env_steps']} "
                           f"({counters['updates']} updates, {len(replay)} steps in replay)")
        try:
            while counters["env_steps"] < cfg.run.steps:
                random_phase = counters["env_steps"] < cfg.run.prefill or not reward_sources(cfg.behavior)
                if random_phase:
                    actions = codec.random(rng, envs.num)
                else:
                    actions, policy_state = agent.act(stack_obs(obs_list), is_first, policy_state, mode="explore")
                results = envs.step([codec.to_env(a) for a in actions])
                is_first = np.zeros(envs.num, bool)
                r_sems = self._score([r[0] for r in results], [r[4] for r in results])
                for i, (obs, reward, terminated, truncated, info) in enumerate(results):
                    ep = episodes[i]
                    last = bool(terminated or truncated)
                    self._store(replay, streams[i], ep, obs, actions[i], float(reward), False, last,
                                bool(terminated), info, r_sems[i])
                    obs_list[i] = obs
                    if last:
                        counters["episodes"] += 1
                        for name, count in ep.counts.items():
                            totals[name] += count
                        record = {"env_steps": counters["env_steps"] + envs.num, "episode": ep.id,
                                  "length": ep.length, "return": ep.ret, "r_sem": ep.r_sem,
                                  "terminated": bool(terminated),
                                  **{f"interactions/{k}": v for k, v in ep.counts.items()}}
                        episode_log.write(record)
                        tb.add_scalar("episode/return", ep.ret, record["env_steps"])
                        tb.add_scalar("episode/length", ep.length, record["env_steps"])
                        episodes[i] = _Episode(envs.interaction_names)
                        obs, info = envs.reset_one(i, seed=cfg.env.seed + 1000 * i + counters["episodes"])
                        obs_list[i] = obs
                        is_first[i] = True
                        self._store(replay, streams[i], episodes[i], obs, zero_action, 0.0, True, False,
                                    False, info, self._score([obs], [info])[0])
                counters["env_steps"] += envs.num
                progress.advance(envs.num)

                if counters["env_steps"] >= cfg.run.prefill and replay.can_sample(cfg.agent.batch_length):
                    due = int((counters["env_steps"] - cfg.run.prefill) * cfg.agent.train_ratio / batch_steps)
                    while counters["updates"] < due:
                        batch = replay.sample(cfg.agent.batch_size, cfg.agent.batch_length)
                        metrics = agent.train_step({k: torch.from_numpy(v) for k, v in batch.items()})
                        counters["updates"] += 1
                        for k, v in metrics.items():
                            train_sums[k] += float(v)
                        train_count += 1

                if next_eval is not None and counters["env_steps"] >= next_eval:
                    self._evaluate(agent, codec, counters, metrics_log, tb)
                    next_eval += cfg.run.eval_every
                if next_report is not None and counters["env_steps"] >= next_report:
                    from sensei.report.openloop import log_openloop

                    log_openloop(tb, agent, self.run_dir, counters["env_steps"])
                    next_report += cfg.run.report_every
                if counters["env_steps"] >= next_log or counters["env_steps"] >= cfg.run.steps:
                    now = time.time()
                    dt = max(now - last_log[0], 1e-9)
                    record = {"env_steps": counters["env_steps"], "updates": counters["updates"],
                              "episodes": counters["episodes"], "replay_steps": len(replay),
                              "fps": (counters["env_steps"] - last_log[1]) / dt,
                              "updates_per_s": (counters["updates"] - last_log[2]) / dt,
                              **{f"train/{k}": v / train_count for k, v in train_sums.items()},
                              **{f"interactions_total/{k}": v for k, v in totals.items()}}
                    metrics_log.write(record)
                    for k, v in record.items():
                        if k != "env_steps":
                            tb.add_scalar(k, v, counters["env_steps"])
                    progress.update(status=status_text(record))
                    train_sums.clear()
                    train_count = 0
                    last_log = (now, counters["env_steps"], counters["updates"])
                    next_log = counters["env_steps"] + cfg.run.log_every
                if counters["env_steps"] >= next_ckpt:
                    self._save_checkpoint(agent, replay, counters, totals)
                    next_ckpt = counters["env_steps"] + cfg.run.checkpoint_every
        except KeyboardInterrupt:
            self._save_checkpoint(agent, replay, counters, totals)
            raise
        finally:
            progress.close()
            metrics_log.close()
            episode_log.close()
            tb.close()
        self._save_checkpoint(agent, replay, counters, totals)
        return dict(counters)

    # ------------------------------------------------------------------------------------
    def _store(self, replay: Replay, stream: str, ep: _Episode, obs: dict, action: np.ndarray,
               reward: float, is_first: bool, is_last: bool, is_terminal: bool, info: dict,
               r_sem: float | None) -> None:
        step: dict[str, Any] = {
            "image": obs["image"], "action": np.asarray(action, np.float32),
            "reward": np.float32(reward), "is_first": is_first, "is_last": is_last,
            "is_terminal": is_terminal, "episode": np.int64(ep.id), "step": np.int32(ep.length),
            "oracle_score": np.float32(info["oracle_score"]),
            "interactions": info["interactions"], "oracle": info["oracle"],
            "task_rewards": info.get("task_rewards", {}), "frames": info["frames"],
        }
        if "vector" in obs:
            step["vector"] = obs["vector"]
        if "state" in info:  # a simulator state the env can re-render frames from
            step["state"] = np.asarray(info["state"])
        if r_sem is not None:
            step["r_sem"] = np.float32(r_sem)
            ep.r_sem += r_sem
        replay.add(stream, step)
        if not is_first:
            ep.length += 1
            ep.ret += reward if self.cfg.run.task == "reward" else float(info["task_rewards"][self.cfg.run.task])
        for name, flag in info["interactions"].items():
            ep.counts[name] += int(bool(flag))

    def _evaluate(self, agent, codec: ActionCodec, counters: dict, log: JsonlWriter, tb) -> None:
        cfg = self.cfg
        env = env_factory(cfg.env.id, max_steps=cfg.env.max_steps, **cfg.env.kwargs)()
        returns, lengths = [], []
        try:
            for k in range(cfg.run.eval_episodes):
                obs, _ = env.reset(seed=10_000 + k)
                state = agent.initial_state(1)
                first, done, ret, length = np.ones(1, bool), False, 0.0, 0
                while not done:
                    action, state = agent.act(stack_obs([obs]), first, state, mode="eval")
                    obs, reward, terminated, truncated, _ = env.step(codec.to_env(action[0]))
                    first = np.zeros(1, bool)
                    ret += float(reward)
                    length += 1
                    done = terminated or truncated
                returns.append(ret)
                lengths.append(length)
        finally:
            env.close()
        record = {"env_steps": counters["env_steps"], "eval/return": float(np.mean(returns)),
                  "eval/length": float(np.mean(lengths))}
        log.write(record)
        tb.add_scalar("eval/return", record["eval/return"], counters["env_steps"])

    def _save_checkpoint(self, agent, replay: Replay, counters: dict, totals: dict) -> None:
        replay.flush()
        state = {
            "agent": agent.checkpoint_state(), "counters": dict(counters), "totals": dict(totals),
            "replay": replay.state(), "torch_rng": torch.get_rng_state(),
            "numpy_rng": np.random.get_state(), "python_rng": random.getstate(),
            "config": to_dict(self.cfg),
        }
        atomic_save(self.run_dir / CHECKPOINT, lambda path: torch.save(state, path))

    def _load_checkpoint(self, agent, replay: Replay, counters: dict, totals: dict) -> bool:
        path = self.run_dir / CHECKPOINT
        if not path.exists():
            return False
        state = torch.load(path, map_location="cpu", weights_only=False)
        agent.load_checkpoint_state(state["agent"])
        counters.update(state["counters"])
        totals.update(state.get("totals", {}))
        replay.load_state(state["replay"])
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(state["numpy_rng"])
        random.setstate(state["python_rng"])
        return True


def load_world_model(agent, run_dir: str | Path) -> None:
    """Initialise ``agent``'s world model from the latest checkpoint of another run.

    Heads the new agent does not have (e.g. ``r_sem`` when finetuning a SENSEI world model
    with a task-only behaviour) are left out; every other tensor must match in shape.
    """
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        raise SenseiError(f"{run_dir} has no checkpoint to initialise from (expected {path})")
    nets = torch.load(path, map_location="cpu", weights_only=False)["agent"]["nets"]
    prefix = "world_model."
    own = agent.world_model.state_dict()
    weights = {k[len(prefix):]: v for k, v in nets.items() if k.startswith(prefix) and k[len(prefix):] in own}
    mismatched = [k for k, v in weights.items() if v.shape != own[k].shape]
    if mismatched:
        raise SenseiError(f"world model of {run_dir} has other sizes ({mismatched[0]}); finetune with its config")
    missing = [k for k in own if k not in weights and not k.startswith("heads.")]
    if missing:
        raise SenseiError(f"world model of {run_dir} lacks {missing[0]}; finetune with its config")
    agent.world_model.load_state_dict(weights, strict=False)


def read_checkpoint_counters(run_dir: str | Path) -> dict[str, int] | None:
    """The step counters of a run's latest checkpoint, or None when it has none."""
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        return None
    return dict(torch.load(path, map_location="cpu", weights_only=False)["counters"])


def status_text(record: dict) -> str:
    """The progress bar's status column of a metrics record."""
    text = f"fps {record['fps']:.0f} ups {record['updates_per_s']:.2f}"
    loss = record.get("train/wm/loss")
    return text + (f" wm_loss {loss:.3g}" if loss is not None else "")
