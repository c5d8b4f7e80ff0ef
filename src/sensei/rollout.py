"""One rollout: a policy playing whole episodes of one env, for every evaluation.

The policy is anything with Stable-Baselines3's ``predict(observation, state, episode_start,
deterministic) -> (action, state)``: a run's :class:`sensei.policy.Policy` or an SB3 model. The
training loop's evaluation (:class:`sensei.run.Trainer`), ``sensei eval`` (:mod:`sensei.eval`, with
a :class:`Watcher` recording frames and per-step series for its videos) and the SB3 baselines'
evaluation all play their episodes here::

    episode = play(env, policy, seed=cfg.run.eval_seed)          # return, length, terminated
    record = evaluate_policy(env, policy, episodes=cfg.run.eval_episodes, seed=cfg.run.eval_seed)

The k-th episode of a series is reset with seed ``seed + k`` (None: the env draws its own, as an
SB3 baseline's env does from its seed sequence).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class Predictor(Protocol):
    """SB3's acting interface (sensei's Policy has it too)."""

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[Any, Any]: ...


class Watcher:
    """What a rollout shows an observer, step by step; the base class watches nothing."""

    #: Whether the last observation is filtered once more at the end (a per-frame series needs a value there).
    final_filter = False

    def start(self, obs: dict[str, Any], info: dict[str, Any]) -> None:
        """The episode's first observation."""

    def acted(self, obs: dict[str, Any], info: dict[str, Any], state: Any) -> None:
        """The policy acted on ``obs`` (``info`` its env info); ``state`` is its state after that."""

    def stepped(self, reward: float, info: dict[str, Any]) -> None:
        """The env stepped: the reward and the info of the observation reached."""

    def end(self, obs: dict[str, Any], info: dict[str, Any], state: Any) -> None:
        """The episode ended on ``obs``; with :attr:`final_filter`, ``state`` has filtered it once more."""


@dataclass
class Episode:
    """One played episode: the return of the env's reward, the steps taken, whether it terminated."""

    ret: float
    length: int
    terminated: bool


def play(env: Any, policy: Predictor, seed: int | None = None, deterministic: bool = True,
         watcher: Watcher | None = None) -> Episode:
    """One episode of ``policy`` on ``env``, reset with ``seed``."""
    watcher = watcher or Watcher()
    obs, info = env.reset(seed=seed)
    watcher.start(obs, info)
    state, ret, length, done, terminated = None, 0.0, 0, False, False
    while not done:
        action, state = policy.predict(obs, state, deterministic=deterministic)
        watcher.acted(obs, info, state)
        obs, reward, terminated, truncated, info = env.step(action)
        ret += float(reward)
        length += 1
        done = bool(terminated or truncated)
        watcher.stepped(float(reward), info)
    if watcher.final_filter:
        _, state = policy.predict(obs, state, deterministic=deterministic)
    watcher.end(obs, info, state)
    return Episode(ret, length, bool(terminated))


def evaluate_policy(env: Any, policy: Predictor, episodes: int, seed: int | None = None,
                    deterministic: bool = True) -> dict[str, float]:
    """``episodes`` episodes (seeds ``seed + k``): ``{"eval/return": mean, "eval/length": mean}``, the
    record the training loops log."""
    played = [play(env, policy, None if seed is None else seed + k, deterministic) for k in range(episodes)]
    return {"eval/return": float(np.mean([e.ret for e in played])),
            "eval/length": float(np.mean([e.length for e in played]))}
