"""The loop: act in parallel envs, store every step, train at ``train_ratio``, log, evaluate, checkpoint, resume.

The run folder it works in (its files, the checkpoint it resumes from, what a resume drops) is a
:class:`sensei.rundir.RunFolder`; what it stores per step is :mod:`sensei.episode`'s; when it logs,
evaluates and checkpoints are :mod:`sensei.schedule` objects counted from the step it starts at.
A finished run re-run does nothing.
"""

from __future__ import annotations

import random
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sensei import guard, paths
from sensei.agent import Agent
from sensei.agent.behaviors import SwitchWatch, behavior_spec, reward_sources
from sensei.config import Config, to_dict
from sensei.data import chunks
from sensei.data.replay import Replay, check_batch_length
from sensei.envs.base import env_factory
from sensei.envs.codec import ActionCodec
from sensei.envs.vector import VectorEnv, stack_obs
from sensei.episode import EpisodeStats, FrameScorer, Transition
from sensei.errors import ConfigError, SenseiError, warn
from sensei.progress import ProgressBar
from sensei.report.logger import RunLogger
from sensei.report.openloop import log_openloop
from sensei.rundir import RunFolder
from sensei.schedule import Every, Ratio
from sensei.utils import JsonlWriter, seed_everything
from sensei.variants import describe_variant, resolve_variant

_UNREAD = object()


class Trainer:
    """Runs one training (or collection) job in a run folder; :meth:`run` resumes if possible."""

    def __init__(self, cfg: Config, run_dir: str | Path, kind: str = "train",
                 scorer: Callable[[np.ndarray, np.ndarray | None], np.ndarray] | None = None,
                 init_from: str | Path | None = None, replay_sources: tuple = ()):
        """``scorer``: R_psi as ``score(frames, vectors)`` (default: ``motif.checkpoint``'s); ``init_from``: a
        run folder whose world model initialises this run's (finetuning); ``replay_sources``: run folders
        whose replay is sampled too. Both are kept in run.json."""
        if scorer is None and not cfg.motif.checkpoint and behavior_spec(cfg.behavior.name).needs_motif:
            raise ConfigError(f"behavior {cfg.behavior.name!r} needs a semantic reward model: "
                              "motif.checkpoint=FOLDER (written by `sensei distill`)")
        check_batch_length(cfg, replay_sources)  # a batch no stream can hold: refused before any work
        self.folder = RunFolder(run_dir)
        self.info, self._state = self.folder.open(cfg, kind, init_from, replay_sources)
        self.cfg = cfg  # as given: variant keys left at null follow behavior.variant (saved so)
        self.resolved = resolve_variant(cfg)  # what the run uses (sensei.variants)
        self.run_dir = Path(run_dir)
        self.scorer = (FrameScorer(scorer, reference_spread=getattr(scorer, "reference_spread", None))
                       if scorer is not None else FrameScorer.for_config(cfg, self.resolved))

    def run(self) -> dict[str, Any]:
        """Train until ``run.steps`` env steps; returns the final counters. The run folder is locked
        for the whole run (a second process is refused); SIGTERM is handled as Ctrl-C (checkpoint)."""
        with guard.hold(self.run_dir), guard.sigterm_as_interrupt(defer=True):  # raised between two steps
            return self._run()

    def _run(self) -> dict[str, Any]:
        cfg = self.cfg
        state, self._state = self._state, _UNREAD  # read when the folder was checked; again on a later call
        if state is _UNREAD:
            state = self.folder.read_checkpoint()
        if state is not None and state["counters"]["env_steps"] >= cfg.run.steps:
            print(f"{self.run_dir} is complete at step {state['counters']['env_steps']} (run.steps = "
                  f"{cfg.run.steps}); nothing to do", flush=True)
            return dict(state["counters"])
        if cfg.agent.threads:
            torch.set_num_threads(cfg.agent.threads)
        seed_everything(cfg.run.seed)
        factories = [env_factory(cfg.env.id, seed=cfg.env.seed + 1000 * i, max_steps=cfg.env.max_steps,
                                 obs=cfg.env.obs, **cfg.env.kwargs) for i in range(cfg.env.num_envs)]
        envs = VectorEnv(factories, parallel=cfg.env.parallel)
        try:
            return self._loop(envs, state)
        finally:
            envs.close()

    def _loop(self, envs: VectorEnv, state: dict[str, Any] | None) -> dict[str, Any]:
        cfg, counters = self.cfg, self._start(envs, state)
        start = counters["env_steps"]
        train = self._train_ratio()
        evaluate = Every(cfg.run.eval_every, start, anchored=True)
        report = Every(cfg.run.report_every, start, anchored=True)
        log, checkpoint = Every(cfg.run.log_every, start), Every(cfg.run.checkpoint_every, start)
        try:
            while counters["env_steps"] < cfg.run.steps:
                guard.check_terminated()  # SIGTERM: checkpoint here, where every env's step is stored and counted
                self._env_step()
                step = counters["env_steps"]
                self._train(train(step, counters["updates"]))
                if evaluate(step):
                    self._evaluate()
                if report(step):
                    self._report()
                if log(step) or step >= cfg.run.steps:
                    self._log()
                if checkpoint(step):
                    self._save_checkpoint()
        except KeyboardInterrupt:
            self._save_checkpoint()
            raise
        finally:
            for closing in (self.progress, self.metrics_log, self.episode_log, self.tb):
                closing.close()
        self._save_checkpoint()
        return dict(counters)

    def _train_ratio(self) -> Ratio:
        """Updates due per env step: ``agent.train_ratio`` replayed steps per step after the prefill."""
        cfg = self.cfg
        return Ratio(cfg.agent.train_ratio, per=cfg.agent.batch_size * cfg.agent.batch_length, start=cfg.run.prefill)

    # -- the parts of one loop iteration ---------------------------------------------------------
    def _start(self, envs: VectorEnv, state: dict[str, Any] | None) -> dict[str, int]:
        """Build the agent and the replay, rewind the folder to ``state`` and restore it (None: a fresh
        start), open the logs, start every env's episode, pin the folder; returns the counters."""
        cfg = self.cfg
        self.envs, self.codec = envs, ActionCodec(envs.action_space)
        planned = self._train_ratio().total(cfg.run.steps)  # agent.compile=auto compiles long runs
        self.agent = Agent(envs.observation_space, envs.action_space, cfg, planned_updates=planned)
        self.agent.exploration_reward.reference_spread = self.scorer.reference_spread
        self.info["precision"] = {"chosen": self.agent.precision.precision, "reason": self.agent.precision.reason}
        self.info["compile"] = {"pieces": list(self.agent.compiled), "reason": self.agent.compile_reason}
        self.folder.drop_after(state)
        self.replay = Replay(self.run_dir, cfg.replay, seed=cfg.run.seed, task=cfg.run.task,
                             sources=tuple(self.info.get("replay_sources") or ()))
        self.rng = np.random.default_rng(cfg.run.seed)
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0}
        self.totals: dict[str, int] = defaultdict(int)
        if state is not None:
            self._restore(state)
            self.rng = np.random.default_rng([cfg.run.seed, self.counters["env_steps"]])
        elif self.info.get("init_from"):
            load_world_model(self.agent, self.info["init_from"])
        steps, updates = self.counters["env_steps"], self.counters["updates"]
        self.metrics_log = JsonlWriter(self.folder / paths.METRICS_FILE)
        self.episode_log = JsonlWriter(self.folder / paths.EPISODES_FILE)
        self.tb = RunLogger(self.run_dir, cfg, purge_step=steps + 1 if state is not None else None)
        self.streams = [chunks.new_stream_id(i) for i in range(envs.num)]
        self.episodes: list[EpisodeStats] = [None] * envs.num
        self.obs: list[dict] = [None] * envs.num
        self.is_first = np.ones(envs.num, bool)
        for i in range(envs.num):
            self._reset(i)
        self.folder.pin(cfg, self.info)
        self.policy_state = self.agent.initial_state(envs.num)
        self.train_sums: dict[str, float] = defaultdict(float)
        self.train_count = 0
        self.switch_watch = SwitchWatch(self.resolved.behavior.threshold, quantile=cfg.behavior.quantile)
        self.last_log = (time.time(), steps, updates)
        self.progress = ProgressBar(cfg.run.steps, f"{cfg.behavior.name} {cfg.env.id}", done=steps,
                                    enabled=cfg.run.progress, fields={"status": status_parts(self.counters)},
                                    eta_after=cfg.run.prefill)  # random prefill steps are far faster: not in the ETA
        reason = f"{self.agent.precision.reason}; {self.agent.compile_reason}"
        self.progress.print(f"{reason}; {describe_variant(cfg)}" if behavior_spec(cfg.behavior.name).switch else reason)
        if state is not None:
            self.progress.print(f"resumed {self.run_dir} at step {steps} ({updates} updates, "
                                f"{len(self.replay)} steps in replay)")
        return self.counters

    def _env_step(self) -> None:
        """One step of every env: act (randomly while prefilling or without a reward), store each
        transition, start the next episode where one ended."""
        num = self.envs.num
        if self.counters["env_steps"] < self.cfg.run.prefill or not reward_sources(self.cfg.behavior):
            actions = self.codec.random(self.rng, num)
        else:
            actions, self.policy_state = self.agent.act(stack_obs(self.obs), self.is_first, self.policy_state,
                                                        mode="explore")
        results = self.envs.step([self.codec.to_env(a) for a in actions])
        self.is_first = np.zeros(num, bool)
        r_sems = self.scorer([r[0] for r in results], [r[4] for r in results])
        for i, (obs, reward, terminated, truncated, info) in enumerate(results):
            last = bool(terminated or truncated)
            self._store(i, Transition(obs, info, actions[i], float(reward), is_last=last,
                                      is_terminal=bool(terminated), r_sem=r_sems[i]))
            self.obs[i] = obs
            if last:
                self._end_episode(i, bool(terminated))
        self.counters["env_steps"] += num
        self.progress.advance(num)

    def _store(self, i: int, t: Transition) -> None:
        self.replay.add(self.streams[i], self.episodes[i].add(t))

    def _reset(self, i: int) -> None:
        """Start env ``i``'s next episode and store its first observation."""
        self.episodes[i] = EpisodeStats(self.envs.interaction_names, self.cfg.run.task)
        obs, info = self.envs.reset_one(i, seed=self.cfg.env.seed + 1000 * i + self.counters["episodes"])
        self.obs[i] = obs
        self.is_first[i] = True
        self._store(i, Transition(obs, info, np.zeros(self.codec.dim, np.float32), is_first=True,
                                  r_sem=self.scorer([obs], [info])[0]))

    def _end_episode(self, i: int, terminated: bool) -> None:
        """Log env ``i``'s finished episode (counted at the end of this step) and start its next one."""
        ep = self.episodes[i]
        self.counters["episodes"] += 1
        for name, count in ep.counts.items():
            self.totals[name] += count
        record = ep.record(self.counters["env_steps"] + self.envs.num, terminated)
        self.episode_log.write(record)
        self.tb.add_scalar("episode/return", ep.ret, record["env_steps"])
        self.tb.add_scalar("episode/length", ep.length, record["env_steps"])
        self._reset(i)

    def _train(self, updates: int) -> None:
        """``updates`` train steps on replayed batches, once some stream holds a whole batch sequence."""
        cfg = self.cfg.agent
        if not updates or not self.replay.can_sample(cfg.batch_length):
            return
        for _ in range(updates):
            batch = self.replay.sample(cfg.batch_size, cfg.batch_length)
            metrics = self.agent.train_step({k: torch.from_numpy(v) for k, v in batch.items()})
            self.counters["updates"] += 1
            for k, v in metrics.items():
                self.train_sums[k] += float(v)
            self.train_count += 1

    def _log(self) -> None:
        """One metrics record: counters, speeds and the mean train metrics since the last one."""
        now, counters = time.time(), self.counters
        dt = max(now - self.last_log[0], 1e-9)
        record = {"env_steps": counters["env_steps"], "updates": counters["updates"],
                  "episodes": counters["episodes"], "replay_steps": len(self.replay),
                  "fps": (counters["env_steps"] - self.last_log[1]) / dt,
                  "updates_per_s": (counters["updates"] - self.last_log[2]) / dt,
                  **{f"train/{k}": v / self.train_count for k, v in self.train_sums.items()},
                  **{f"interactions_total/{k}": v for k, v in self.totals.items()}}
        self.metrics_log.write(record)
        if (stuck := self.switch_watch.check(record)) is not None:
            warn(stuck)
        for k, v in record.items():
            if k != "env_steps":
                self.tb.add_scalar(k, v, counters["env_steps"])
        self.progress.update(status=status_parts(record))
        self.train_sums.clear()
        self.train_count = 0
        self.last_log = (now, counters["env_steps"], counters["updates"])

    def _evaluate(self) -> None:
        """``run.eval_episodes`` episodes of the task policy's mode on a fresh env: mean return and length."""
        cfg = self.cfg
        env = env_factory(cfg.env.id, max_steps=cfg.env.max_steps, obs=cfg.env.obs, **cfg.env.kwargs)()
        returns, lengths = [], []
        try:
            for k in range(cfg.run.eval_episodes):
                obs, _ = env.reset(seed=10_000 + k)
                state = self.agent.initial_state(1)
                first, done, ret, length = np.ones(1, bool), False, 0.0, 0
                while not done:
                    action, state = self.agent.act(stack_obs([obs]), first, state, mode="eval")
                    obs, reward, terminated, truncated, _ = env.step(self.codec.to_env(action[0]))
                    first = np.zeros(1, bool)
                    ret += float(reward)
                    length += 1
                    done = terminated or truncated
                returns.append(ret)
                lengths.append(length)
        finally:
            env.close()
        step = self.counters["env_steps"]
        record = {"env_steps": step, "updates": self.counters["updates"], "eval/return": float(np.mean(returns)),
                  "eval/length": float(np.mean(lengths))}
        self.metrics_log.write(record)
        self.tb.add_scalar("eval/return", record["eval/return"], step)

    def _report(self) -> None:
        log_openloop(self.tb, self.agent, self.run_dir, self.counters["env_steps"])

    def _save_checkpoint(self) -> None:
        self.replay.flush()
        self.folder.write_checkpoint({
            "agent": self.agent.checkpoint_state(), "counters": dict(self.counters), "totals": dict(self.totals),
            "replay": self.replay.state(), "torch_rng": torch.get_rng_state(),
            "numpy_rng": np.random.get_state(), "python_rng": random.getstate(),
            "config": to_dict(self.cfg),
        })

    def _restore(self, state: dict[str, Any]) -> None:
        self.agent.load_checkpoint_state(state["agent"])
        self.counters.update(state["counters"])
        self.totals.update(state.get("totals", {}))
        self.replay.load_state(state["replay"])
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(state["numpy_rng"])
        random.setstate(state["python_rng"])


def load_world_model(agent, run_dir: str | Path) -> None:
    """Initialise ``agent``'s world model from the latest checkpoint of another run.

    Heads the new agent does not have (e.g. ``r_sem`` when finetuning a SENSEI world model
    with a task-only behaviour) are left out; every other tensor must match in shape.
    """
    folder = RunFolder(run_dir)
    state = folder.read_checkpoint()
    if state is None:
        raise SenseiError(f"{run_dir} has no checkpoint to initialise from (expected {folder.latest})")
    nets = state["agent"]["nets"]
    prefix = "world_model."
    own = agent.world_model.state_dict()
    weights = {k[len(prefix):]: v for k, v in nets.items() if k.startswith(prefix) and k[len(prefix):] in own}
    mismatched = [k for k, v in weights.items() if v.shape != own[k].shape]
    if mismatched:
        raise SenseiError(f"world model of {run_dir} has other sizes ({mismatched[0]})", fix="finetune with its config")
    missing = [k for k in own if k not in weights and not k.startswith("heads.")]
    if missing:
        raise SenseiError(f"world model of {run_dir} lacks {missing[0]}", fix="finetune with its config")
    agent.world_model.load_state_dict(weights, strict=False)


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
