"""The loop: act in parallel envs, store every step, train at ``train_ratio``, log, checkpoint, resume.

A run folder holds::

    config.yaml          the resolved config (a resumed run must match it, except run.steps)
    run.json             what kind of run this is (train / collect = initial dataset D_init)
    replay/              the steps, as chunk files (sensei.data.chunks)
    checkpoints/latest.pt  agent + optimisers + normalisers + counters + RNG + the chunks it counts,
                         written atomically; checkpoints/previous.pt is the one before
    metrics.jsonl        one record per log interval; episodes.jsonl one per finished episode
    tb/                  TensorBoard events (wandb/ + wandb.json with run.logger=wandb)

The checkpoint is the truth. Re-running the same command on the same folder continues from
``checkpoints/latest.pt`` (or, when that one is unreadable, from ``previous.pt`` with a warning):
chunk files and log rows written after that checkpoint are dropped, the counters restart from it
and every env starts a fresh episode in a new stream. Without a checkpoint the run starts afresh.
A finished run re-run does nothing. ``config.yaml`` and ``run.json`` are written only once the run
has really started (the envs were built and their first observations stored), so a typo in a
command leaves the folder usable.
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

from sensei import guard, paths
from sensei.agent.behaviors import SwitchWatch, behavior_spec, reward_sources
from sensei.config import (TRAINING_SECTIONS, Config, changed_keys, describe_changes, from_dict, read_config,
                           save_config, to_dict)
from sensei.data import chunks
from sensei.data.replay import Replay, check_batch_length, prune
from sensei.envs.base import env_factory
from sensei.envs.vector import VectorEnv, stack_obs
from sensei.errors import ConfigError, SenseiError, warn
from sensei.progress import ProgressBar
from sensei.report.logger import RunLogger
from sensei.variants import describe_variant, resolve_variant, reward_options
from sensei.utils import (JsonlWriter, atomic_save, atomic_write_text, clean_tmp_files, ensure_dir, resolve_device,
                          seed_everything, truncate_jsonl, verified_torch_load)

CHECKPOINT = paths.CHECKPOINT_FILE
PREVIOUS_CHECKPOINT = paths.PREVIOUS_CHECKPOINT_FILE
_UNREAD = object()
# Keys that may differ between the saved config of a run and the command resuming it.
RESUMABLE_CHANGES = {"run.steps", "run.progress", "run.log_every", "run.checkpoint_every",
                     "run.eval_every", "run.report_every", "run.logger", "agent.threads", "agent.device",
                     "agent.precision", "agent.compile", "agent.compile_pieces", "agent.compile_cache",
                     # how the same update is computed; re-chosen per machine
                     "motif.allow_env_mismatch",
                     "motif.checkpoint"}  # generation 2 swaps the reward model and continues


def check_run_dir(run_dir: str | Path, cfg: Config, kind: str = "train", init_from: str | Path | None = None,
                  replay_sources: tuple = ()) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Create or reopen a run folder; a reopened one must have been started with the same config (the
    checkpoint's, else config.yaml's). Writes nothing but the folder; returns what run.json holds (or
    will hold once the run starts) and the checkpoint state to resume from (None: a fresh start)."""
    run_dir = Path(run_dir)
    ensure_dir(run_dir)
    guard.check_free(run_dir)  # a second process on the folder is refused before it reads or cleans anything
    clean_tmp_files(run_dir)
    state = read_checkpoint(run_dir)
    saved = _saved_config(run_dir, state)
    if saved is not None:
        changed = changed_keys(saved, cfg, sections=TRAINING_SECTIONS, allowed=RESUMABLE_CHANGES)
        if changed:
            raise ConfigError(
                f"{run_dir} was started with another config ({describe_changes(saved, cfg, changed)}); resume "
                f"with the same settings or choose a new --run-dir")
    info_path = run_dir / paths.RUN_INFO_FILE
    if info_path.exists():
        try:
            return json.loads(info_path.read_text()), state
        except ValueError:
            warn(f"{info_path} is unreadable; it is written again when the run continues")
    return {"kind": kind, "env": cfg.env.id, "behavior": cfg.behavior.name,
            "initial_dataset": bool(cfg.run.initial_dataset),
            "init_from": str(init_from) if init_from else None,
            "replay_sources": [str(p) for p in replay_sources],
            "created": time.strftime("%Y-%m-%dT%H:%M:%S")}, state


def pin_run_dir(run_dir: str | Path, cfg: Config, info: dict[str, Any]) -> None:
    """Write config.yaml and run.json: the run has really started (env built, first step stored)."""
    precision = (info.get("precision") or {}).get("reason")
    save_config(cfg, Path(run_dir) / paths.CONFIG_FILE, notes=[f"this start: {precision}"] if precision else [])
    atomic_write_text(Path(run_dir) / paths.RUN_INFO_FILE, json.dumps(info, indent=1))


def _saved_config(run_dir: Path, state: dict[str, Any] | None) -> Config | None:
    """The config a run folder was started with: the checkpoint's (the truth), else config.yaml's;
    None for a new run. A damaged config.yaml is a warning: it is written again when the run goes on."""
    path = run_dir / paths.CONFIG_FILE
    if state is not None and "config" in state:
        truth = from_dict(state["config"])
        if path.exists():
            try:
                differ = changed_keys(read_config(path), truth, sections=TRAINING_SECTIONS, allowed=RESUMABLE_CHANGES)
                problem = f"{path} differs from the checkpoint's config ({', '.join(differ[:4])})" if differ else ""
            except ConfigError as err:
                problem = str(err).split("; restore it")[0]
            if problem:
                warn(f"{problem}; the checkpoint's config is used (config.yaml is written again)")
        return truth
    if not path.exists():
        return None
    try:
        return read_config(path)
    except ConfigError as err:
        warn(f"{str(err).split('; restore it')[0]}; the run has no checkpoint, so it starts afresh")
        return None


def read_checkpoint(run_dir: str | Path, quiet: bool = False) -> dict[str, Any] | None:
    """The state of a run's latest readable checkpoint: latest.pt, else previous.pt (with a warning
    unless ``quiet``); None when the run has none. A SenseiError naming the fix when none is readable."""
    run_dir = Path(run_dir)
    problems = []
    for path in (run_dir / CHECKPOINT, run_dir / PREVIOUS_CHECKPOINT):
        if not path.exists():
            if path.name == Path(CHECKPOINT).name and (run_dir / PREVIOUS_CHECKPOINT).exists():
                problems.append(f"{path} is missing (a kill while it was replaced?)")
            continue
        try:
            state = verified_torch_load(path)
            if not isinstance(state, dict) or "counters" not in state:
                raise ValueError("not a sensei checkpoint")
        except Exception as err:  # noqa: BLE001 - torch raises many kinds for a torn or garbled file
            first_line = (str(err).splitlines() or [""])[0][:100]
            problems.append(f"{path} is unreadable ({type(err).__name__}: {first_line})")
            continue
        if problems and not quiet:
            warn(f"{problems[0]}; resuming from {path} (step {state['counters']['env_steps']})")
        state["file"] = str(path)  # which of the two was read
        return state
    if problems and any("unreadable" in p for p in problems):
        raise SenseiError(f"{problems[-1]} and no earlier checkpoint is readable; `sensei doctor {run_dir} --fix` "
                          "moves it aside so that the run restarts from step 0")
    return None


def write_checkpoint(run_dir: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` as latest.pt atomically, keeping the checkpoint it replaces as previous.pt."""
    import io

    run_dir = Path(run_dir)
    latest, previous = run_dir / CHECKPOINT, run_dir / PREVIOUS_CHECKPOINT
    buf = io.BytesIO()
    torch.save(state, buf)  # in memory, so that a full disk is an OSError naming the file

    def rotate() -> None:
        if latest.exists():
            latest.replace(previous)

    atomic_save(latest, lambda tmp: Path(tmp).write_bytes(buf.getvalue()), before_replace=rotate)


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
        check_batch_length(cfg, replay_sources)  # a batch no stream can hold: refused before any work
        self.info, self._state = check_run_dir(run_dir, cfg, kind, init_from, replay_sources)
        self.cfg = cfg  # as given: variant keys left at null follow behavior.variant (saved so)
        self.resolved = resolve_variant(cfg)  # what the run uses (sensei.variants)
        self.run_dir = Path(run_dir)
        self.sem_view = "main"  # the annotation frame R_psi scores
        # R_psi's std on its training data in the units the replay stores (the switch's early phase)
        self.reference_spread: float | None = getattr(scorer, "reference_spread", None)
        self.scorer = scorer if scorer is not None else self._load_scorer()

    def _load_scorer(self):
        if not self.cfg.motif.checkpoint:
            return None
        from sensei.motif import load_reward_model
        from sensei.motif.model import check_env

        model = load_reward_model(self.cfg.motif.checkpoint, device=resolve_device(self.cfg.agent.device))
        check_env(model, self.cfg.env.id, self.cfg.motif.allow_env_mismatch)
        self.sem_view = model.metadata.get("train_view", "main")
        options = reward_options(self.resolved)
        self.reference_spread = 1.0 if options["normalize"] else float(model.stats.std)
        return lambda frames, vector: model.score(frames, vector, **options)

    def _score(self, obs_list: list[dict], infos: list[dict]) -> list[float | None]:
        """r_sem of each env's current frame, in one batched call of R_psi (None without one)."""
        if self.scorer is None:
            return [None] * len(infos)
        frames = np.stack([info["frames"][self.sem_view] for info in infos])
        vector = np.stack([obs["vector"] for obs in obs_list]) if "vector" in obs_list[0] else None
        return [float(r) for r in self.scorer(frames, vector)]

    def _pin(self) -> None:
        pin_run_dir(self.run_dir, self.cfg, self.info)

    def _drop_after(self, state: dict[str, Any] | None) -> None:
        """Delete the chunk files and log rows that ``state`` (the checkpoint resumed from) does not count."""
        if state is not None and "chunks" not in state["replay"]:
            return  # a checkpoint written before chunks were counted: keep everything
        deleted, missing = prune(self.run_dir, None if state is None else state["replay"]["chunks"])
        step = 0 if state is None else state["counters"]["env_steps"]
        if deleted:
            print(f"dropped {len(deleted)} replay chunk(s) written after "
                  f"{'the checkpoint' if state else 'the start of a run that never checkpointed'}", flush=True)
        if missing:
            warn(f"{missing} replay chunk(s) counted by the checkpoint are missing (quarantined?); "
                 "continuing without them")
        for name in (paths.METRICS_FILE, paths.EPISODES_FILE):
            truncate_jsonl(self.run_dir / name, "env_steps", step)

    # ------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Train until ``run.steps`` env steps; returns the final counters. The run folder is locked
        for the whole run (a second process is refused); SIGTERM is handled as Ctrl-C (checkpoint)."""
        with guard.hold(self.run_dir), guard.sigterm_as_interrupt(defer=True):  # raised between two steps
            return self._run()

    def _run(self) -> dict[str, Any]:
        cfg = self.cfg
        state, self._state = self._state, _UNREAD  # read when the folder was checked; again on a later call
        if state is _UNREAD:
            state = read_checkpoint(self.run_dir)
        if state is not None and state["counters"]["env_steps"] >= cfg.run.steps:
            print(f"{self.run_dir} is complete at step {state['counters']['env_steps']} (run.steps = "
                  f"{cfg.run.steps}); nothing to do", flush=True)
            return dict(state["counters"])
        if cfg.agent.threads:
            torch.set_num_threads(cfg.agent.threads)
        seed_everything(cfg.run.seed)
        factories = [env_factory(cfg.env.id, seed=cfg.env.seed + 1000 * i, max_steps=cfg.env.max_steps,
                                 **cfg.env.kwargs) for i in range(cfg.env.num_envs)]
        envs = VectorEnv(factories, parallel=cfg.env.parallel)
        try:
            return self._loop(envs, state)
        finally:
            envs.close()

    def _loop(self, envs: VectorEnv, state: dict[str, Any] | None) -> dict[str, Any]:
        from sensei.agent import Agent

        cfg = self.cfg
        codec = ActionCodec(envs.action_space)
        agent = Agent(envs.observation_space, envs.action_space, cfg)
        agent.exploration_reward.reference_spread = self.reference_spread
        self.info["precision"] = {"chosen": agent.precision.precision, "reason": agent.precision.reason}
        self._drop_after(state)
        if state is not None and Path(state["file"]).name != Path(CHECKPOINT).name and (self.run_dir / CHECKPOINT).exists():
            from sensei.doctor import quarantine

            warn(f"moved the unreadable {CHECKPOINT} to {quarantine(self.run_dir, self.run_dir / CHECKPOINT)}")
        replay = Replay(self.run_dir, cfg.replay, seed=cfg.run.seed, task=cfg.run.task,
                        sources=tuple(self.info.get("replay_sources") or ()))
        rng = np.random.default_rng(cfg.run.seed)
        counters = {"env_steps": 0, "updates": 0, "episodes": 0}
        totals: dict[str, int] = defaultdict(int)
        resumed = state is not None
        if resumed:
            self._restore(state, agent, replay, counters, totals)
            rng = np.random.default_rng([cfg.run.seed, counters["env_steps"]])
        elif self.info.get("init_from"):
            load_world_model(agent, self.info["init_from"])

        metrics_log = JsonlWriter(self.run_dir / paths.METRICS_FILE)
        episode_log = JsonlWriter(self.run_dir / paths.EPISODES_FILE)
        tb = RunLogger(self.run_dir, cfg, purge_step=counters["env_steps"] + 1 if resumed else None)
        streams = [chunks.new_stream_id(i) for i in range(envs.num)]
        episodes = [_Episode(envs.interaction_names) for _ in range(envs.num)]
        zero_action = np.zeros(codec.dim, np.float32)
        obs_list = []
        for i in range(envs.num):
            obs, info = envs.reset_one(i, seed=cfg.env.seed + 1000 * i + counters["episodes"])
            obs_list.append(obs)
            self._store(replay, streams[i], episodes[i], obs, zero_action, 0.0, True, False, False, info,
                        self._score([obs], [info])[0])
        self._pin()
        is_first = np.ones(envs.num, bool)
        policy_state = agent.initial_state(envs.num)
        batch_steps = cfg.agent.batch_size * cfg.agent.batch_length
        train_sums: dict[str, float] = defaultdict(float)
        train_count = 0
        switch_watch = SwitchWatch(self.resolved.behavior.threshold, quantile=cfg.behavior.quantile)
        last_log = (time.time(), counters["env_steps"], counters["updates"])
        next_log = counters["env_steps"] + cfg.run.log_every
        next_ckpt = counters["env_steps"] + cfg.run.checkpoint_every
        next_eval = counters["env_steps"] + cfg.run.eval_every if cfg.run.eval_every else None
        next_report = counters["env_steps"] + cfg.run.report_every if cfg.run.report_every else None
        progress = ProgressBar(cfg.run.steps, f"{cfg.behavior.name} {cfg.env.id}", done=counters["env_steps"],
                               enabled=cfg.run.progress, fields={"status": status_parts(counters)},
                               eta_after=cfg.run.prefill)  # random prefill steps are far faster: not in the ETA
        progress.print(f"{agent.precision.reason}; {describe_variant(cfg)}" if behavior_spec(cfg.behavior.name).switch
                       else agent.precision.reason)
        if resumed:
            progress.print(f"resumed {self.run_dir} at step {counters['env_steps']} "
                           f"({counters['updates']} updates, {len(replay)} steps in replay)")
        try:
            while counters["env_steps"] < cfg.run.steps:
                guard.check_terminated()  # SIGTERM: checkpoint here, where every env's step is stored and counted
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
                    if (stuck := switch_watch.check(record)) is not None:
                        warn(stuck)
                    for k, v in record.items():
                        if k != "env_steps":
                            tb.add_scalar(k, v, counters["env_steps"])
                    progress.update(status=status_parts(record))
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
        write_checkpoint(self.run_dir, {
            "agent": agent.checkpoint_state(), "counters": dict(counters), "totals": dict(totals),
            "replay": replay.state(), "torch_rng": torch.get_rng_state(),
            "numpy_rng": np.random.get_state(), "python_rng": random.getstate(),
            "config": to_dict(self.cfg),
        })

    @staticmethod
    def _restore(state: dict[str, Any], agent, replay: Replay, counters: dict, totals: dict) -> None:
        agent.load_checkpoint_state(state["agent"])
        counters.update(state["counters"])
        totals.update(state.get("totals", {}))
        replay.load_state(state["replay"])
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(state["numpy_rng"])
        random.setstate(state["python_rng"])


def load_world_model(agent, run_dir: str | Path) -> None:
    """Initialise ``agent``'s world model from the latest checkpoint of another run.

    Heads the new agent does not have (e.g. ``r_sem`` when finetuning a SENSEI world model
    with a task-only behaviour) are left out; every other tensor must match in shape.
    """
    state = read_checkpoint(run_dir)
    if state is None:
        raise SenseiError(f"{run_dir} has no checkpoint to initialise from (expected {Path(run_dir) / CHECKPOINT})")
    nets = state["agent"]["nets"]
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
    state = read_checkpoint(run_dir, quiet=True)
    return None if state is None else dict(state["counters"])


def status_parts(record: dict) -> list[str]:
    """The progress line's extras for a metrics record (or the counters), most telling first: the line
    drops them from the end when it is short of room. "prefill" while nothing has been trained yet."""
    parts = []
    if not record.get("updates"):
        parts.append("prefill")
    elif "updates_per_s" in record:
        parts.append(f"ups {record['updates_per_s']:.2f}")
    if "fps" in record:
        parts.append(f"fps {record['fps']:.0f}")
    if record.get("train/wm/loss") is not None:
        parts.append(f"wm_loss {record['train/wm/loss']:.3g}")
    return parts


def status_text(record: dict) -> str:
    """The progress bar's status of a metrics record, as one string (see :func:`status_parts`)."""
    return " ".join(status_parts(record))
