"""The loop: act in parallel envs, store every step, train at ``train_ratio``, log, evaluate, checkpoint, resume.

A run is started by a :class:`TrainingRun` (what the phases call): it checks the folder at once and,
when it runs, builds the parts by small factories from the config (:func:`make_envs`,
:func:`make_agent`, :func:`make_replay`, :meth:`RunLogs.open`; R_psi's scorer is
:class:`sensei.trained.FrameScorer`'s), restores them from the checkpoint and hands them to the
:class:`Trainer`, which only runs the loop. The run folder it works in (its files, the checkpoint it
resumes from, what a resume drops) is a :class:`sensei.rundir.RunFolder`; what a checkpoint holds is
:mod:`sensei.trained`'s; what it stores per step is :mod:`sensei.episode`'s; when it logs, evaluates
and checkpoints are :mod:`sensei.schedule` objects counted from the step it starts at; its evaluation
episodes are :mod:`sensei.rollout`'s. A finished run re-run does nothing.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sensei import guard, paths
from sensei.agent import Agent
from sensei.agent.behaviors import SwitchWatch
from sensei.config import Config, to_dict
from sensei.config.behaviors import behavior_spec, reward_sources
from sensei.config.variants import describe_variant
from sensei.data import chunks
from sensei.data.replay import Replay
from sensei.envs.base import env_factory
from sensei.envs.codec import ActionCodec
from sensei.envs.vector import VectorEnv, stack_obs
from sensei.episode import EpisodeStats, Transition
from sensei.errors import ConfigError, warn
from sensei.policy import Policy
from sensei.progress import ProgressBar
from sensei.report.logger import RunLogger
from sensei.report.openloop import log_openloop
from sensei.rollout import evaluate_policy
from sensei.rundir import RunFolder
from sensei.schedule import Every, Ratio
from sensei.trained import FrameScorer, Score, checkpoint_state, restore_rng, world_model_into
from sensei.utils import JsonlWriter, seed_everything

_UNREAD = object()


# -- the parts, each from the config -------------------------------------------------------------
def make_envs(cfg: Config) -> VectorEnv:
    """``env.num_envs`` copies of ``env.id``, copy ``i`` seeded ``env.seed + 1000 i``."""
    factories = [env_factory(cfg.env.id, seed=cfg.env.seed + 1000 * i, max_steps=cfg.env.max_steps,
                             obs=cfg.env.obs, **cfg.env.kwargs) for i in range(cfg.env.num_envs)]
    return VectorEnv(factories, parallel=cfg.env.parallel)


def train_ratio(cfg: Config) -> Ratio:
    """Updates due per env step: ``agent.train_ratio`` replayed steps per step after the prefill."""
    return Ratio(cfg.agent.train_ratio, per=cfg.agent.batch_size * cfg.agent.batch_length, start=cfg.run.prefill)


def make_agent(cfg: Config, envs: VectorEnv, scorer: FrameScorer) -> Agent:
    """The agent for ``envs``' spaces; it knows the run's length (``agent.compile=auto``) and R_psi's spread."""
    planned = train_ratio(cfg).total(cfg.run.steps)
    agent = Agent(envs.observation_space, envs.action_space, cfg, planned_updates=planned)
    agent.exploration_reward.reference_spread = scorer.reference_spread
    return agent


def make_replay(cfg: Config, folder: RunFolder, info: dict[str, Any]) -> Replay:
    """The run's replay, sampling the replay of ``run.json``'s ``replay_sources`` too."""
    return Replay(folder.path, cfg.replay, seed=cfg.run.seed, task=cfg.run.task,
                  sources=tuple(info.get("replay_sources") or ()))


def check_batch_length(cfg: Config, sources: tuple = ()) -> None:
    """A ConfigError before any work when no stream of the run could ever hold ``agent.batch_length``
    steps, so that the world model would never get one update (e.g. a batch length above the run's
    length). A run with replay ``sources`` (finetuning) samples their streams too: not checked."""
    if sources or cfg.run.prefill >= cfg.run.steps:
        return  # nothing trains (prefill covers the run), or the reused replay has streams of its own
    acted = math.ceil(cfg.run.steps / max(cfg.env.num_envs, 1))
    longest = 2 * acted + 1  # each step of an env, plus one first step per episode (episodes of >= 1 step)
    limit, why = longest, f"a run of run.steps={cfg.run.steps} with env.num_envs={cfg.env.num_envs} stores at " \
                          f"most {longest} consecutive steps per env"
    if cfg.replay.capacity is not None and cfg.replay.capacity < limit:
        limit, why = cfg.replay.capacity, f"replay.capacity={cfg.replay.capacity} keeps fewer steps"
    if cfg.agent.batch_length > limit:
        raise ConfigError(f"agent.batch_length={cfg.agent.batch_length} can never be sampled: {why}, so the run "
                          f"would end with 0 updates; lower agent.batch_length (or raise run.steps)")


@dataclass
class RunLogs:
    """Where the loop logs: metrics.jsonl, episodes.jsonl and the scalar logger (TensorBoard / wandb)."""

    metrics: JsonlWriter
    episodes: JsonlWriter
    scalars: RunLogger

    @classmethod
    def open(cls, cfg: Config, run_dir: Path, resumed_at: int | None) -> RunLogs:
        """The logs of the run folder ``run_dir``, appended to; ``resumed_at``: the step a resumed run continues
        from."""
        return cls(JsonlWriter(run_dir / paths.METRICS_FILE), JsonlWriter(run_dir / paths.EPISODES_FILE),
                   RunLogger(run_dir, cfg.run, purge_step=resumed_at + 1 if resumed_at is not None else None,
                             config=to_dict(cfg) if cfg.run.logger in ("wandb", "both") else None))

    def close(self) -> None:
        for log in (self.metrics, self.episodes, self.scalars):
            log.close()


# -- starting a run ------------------------------------------------------------------------------
class TrainingRun:
    """One training (or collection) job in a run folder; :meth:`run` resumes if possible."""

    def __init__(self, cfg: Config, run_dir: str | Path, kind: str = "train", scorer: Score | None = None,
                 init_from: str | Path | None = None, replay_sources: tuple = ()):
        """``scorer``: R_psi as ``score(frames, vectors)`` (default: ``motif.checkpoint``'s); ``init_from``: a
        run folder whose world model initialises this run's (finetuning); ``replay_sources``: run folders
        whose replay is sampled too. Both are kept in run.json. The folder and the config are checked here."""
        if scorer is None and not cfg.motif.checkpoint and behavior_spec(cfg.behavior.name).needs_motif:
            raise ConfigError(f"behavior {cfg.behavior.name!r} needs a semantic reward model: "
                              "motif.checkpoint=FOLDER (written by `sensei distill`)")
        check_batch_length(cfg, replay_sources)  # a batch no stream can hold: refused before any work
        self.folder = RunFolder(run_dir)
        self.info, self._state = self.folder.open(cfg, kind, init_from, replay_sources)
        self.cfg = cfg  # as given: variant keys left at null follow behavior.variant (saved so)
        self.run_dir = Path(run_dir)
        self.scorer = FrameScorer.given(scorer) if scorer is not None else FrameScorer.for_config(cfg)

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
        envs = make_envs(cfg)
        try:
            return self._assemble(envs, state).run()
        finally:
            envs.close()

    def _assemble(self, envs: VectorEnv, state: dict[str, Any] | None) -> Trainer:
        """The parts, restored from ``state`` (None: a fresh start; the folder rewound to it first)."""
        cfg = self.cfg
        agent = make_agent(cfg, envs, self.scorer)
        self.info["precision"] = {"chosen": agent.precision.precision, "reason": agent.precision.reason}
        self.info["compile"] = {"pieces": list(agent.compiled), "reason": agent.compile_reason}
        self.folder.drop_after(state)
        replay = make_replay(cfg, self.folder, self.info)
        if state is not None:
            agent.load_checkpoint_state(state["agent"])
            replay.load_state(state["replay"])
            restore_rng(state)
        elif self.info.get("init_from"):
            world_model_into(agent, self.info["init_from"])
        logs = RunLogs.open(cfg, self.folder.path, state["counters"]["env_steps"] if state is not None else None)
        return Trainer(cfg, self.folder, self.info, agent=agent, replay=replay, envs=envs, logs=logs,
                       scorer=self.scorer, resumed=state)


# -- the loop ------------------------------------------------------------------------------------
class Trainer:
    """The loop over its parts: :meth:`run` steps ``envs``, stores into ``replay``, trains ``agent`` at
    the train ratio, logs into ``logs``, evaluates and checkpoints, from ``resumed``'s counters (None: 0)."""

    def __init__(self, cfg: Config, folder: RunFolder, info: dict[str, Any], *, agent: Agent, replay: Replay,
                 envs: VectorEnv, logs: RunLogs, scorer: FrameScorer, resumed: dict[str, Any] | None = None):
        self.cfg, self.folder, self.info, self.run_dir = cfg, folder, info, folder.path
        self.agent, self.replay, self.envs, self.logs, self.scorer = agent, replay, envs, logs, scorer
        self.resumed = resumed is not None
        self.codec = ActionCodec(envs.action_space)
        self.eval_policy: Policy | None = None  # the task policy, made at the first evaluation
        self.config_record = to_dict(cfg)  # as every checkpoint stores it
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0, **(resumed or {}).get("counters", {})}
        self.totals: dict[str, int] = defaultdict(int, (resumed or {}).get("totals", {}))
        self.rng = (np.random.default_rng([cfg.run.seed, self.counters["env_steps"]]) if resumed is not None
                    else np.random.default_rng(cfg.run.seed))
        self.streams = [chunks.new_stream_id(i) for i in range(envs.num)]
        self.episodes: list[EpisodeStats] = [None] * envs.num  # type: ignore[list-item]  # set by _reset
        self.obs: list[dict] = [None] * envs.num  # type: ignore[list-item]
        self.is_first = np.ones(envs.num, bool)
        self.policy_state = agent.initial_state(envs.num)
        self.train_sums: dict[str, float] = defaultdict(float)
        self.train_count = 0
        self.switch_watch = SwitchWatch(agent.cfg.behavior.threshold, quantile=cfg.behavior.quantile)  # resolved
        steps = self.counters["env_steps"]
        self.last_log = (time.time(), steps, self.counters["updates"])
        self.progress = ProgressBar(cfg.run.steps, f"{cfg.behavior.name} {cfg.env.id}", done=steps,
                                    enabled=cfg.run.progress, fields={"status": status_parts(self.counters)},
                                    eta_after=cfg.run.prefill)  # random prefill steps are far faster: not in the ETA

    def run(self) -> dict[str, Any]:
        """Start every env's episode, pin the folder, then loop until ``run.steps``; returns the counters."""
        cfg, counters = self.cfg, self.counters
        for i in range(self.envs.num):
            self._reset(i)
        self.folder.pin(cfg, self.info)
        # One line for precision and compile, one for the switch's variant (each fits a terminal's width).
        self.progress.print(f"{self.agent.precision.reason}; {self.agent.compile_reason}")
        if behavior_spec(cfg.behavior.name).switch:
            self.progress.print(describe_variant(cfg))
        start = counters["env_steps"]
        if self.resumed:
            self.progress.print(f"resumed {self.run_dir} at step {start} ({counters['updates']} updates, "
                                f"{len(self.replay)} steps in replay)")
        train = train_ratio(cfg)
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
            self.progress.close()
            self.logs.close()
        self._save_checkpoint()
        return dict(counters)

    # -- the parts of one loop iteration ---------------------------------------------------------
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
        self.logs.episodes.write(record)
        self.logs.scalars.add_scalar("episode/return", ep.ret, record["env_steps"])
        self.logs.scalars.add_scalar("episode/length", ep.length, record["env_steps"])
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
        self.logs.metrics.write(record)
        if (stuck := self.switch_watch.check(record)) is not None:
            warn(stuck)
        for k, v in record.items():
            if k != "env_steps":
                self.logs.scalars.add_scalar(k, v, counters["env_steps"])
        self.progress.update(status=status_parts(record))
        self.train_sums.clear()
        self.train_count = 0
        self.last_log = (now, counters["env_steps"], counters["updates"])

    def _evaluate(self) -> None:
        """``run.eval_episodes`` episodes of the task policy (its mode, or sampled: ``run.eval_actions``) on a fresh
        env, seeds from ``run.eval_seed``."""
        cfg = self.cfg
        env = env_factory(cfg.env.id, max_steps=cfg.env.max_steps, obs=cfg.env.obs, **cfg.env.kwargs)()
        try:
            if self.eval_policy is None:
                self.eval_policy = Policy(self.agent, cfg, "task")
            played = evaluate_policy(env, self.eval_policy, cfg.run.eval_episodes, cfg.run.eval_seed,
                                     deterministic=cfg.run.eval_actions == "mode")
        finally:
            env.close()
        step = self.counters["env_steps"]
        record = {"env_steps": step, "updates": self.counters["updates"], **played}
        self.logs.metrics.write(record)
        self.logs.scalars.add_scalar("eval/return", record["eval/return"], step)

    def _report(self) -> None:
        log_openloop(self.logs.scalars, self.agent, self.run_dir, self.counters["env_steps"])

    def _save_checkpoint(self) -> None:
        self.replay.flush()
        self.folder.write_checkpoint(checkpoint_state(self.config_record, {"agent": self.agent.checkpoint_state()},
                                                      self.counters, self.totals, self.replay.state()))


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
