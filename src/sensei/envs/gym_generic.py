"""Any registered gymnasium env with ``rgb_array`` rendering, under the sensei env contract.

Ids are ``gym:<gymnasium id>``, e.g. ``gym:CartPole-v1``; ``gym:<module>:<id>`` imports
``module`` first (it must be importable: on ``PYTHONPATH`` or installed), for envs that register
themselves on import, such as your own (README, "Your own environment"). The env is built with
``gymnasium.make(id, render_mode="rgb_array")`` (``max_steps`` becomes its
``max_episode_steps``) and keeps its own action space and reward.

* ``image``: frame ``main`` resized to 64x64 (the aspect ratio is not kept).
* ``vector``: the observation flattened to float32, when it is a ``Box`` of at most
  :data:`MAX_VECTOR_DIMS` numbers; other observations are not passed on.
* frame ``main``: ``render()`` itself, shrunk so that its longest side is at most
  :data:`MAX_FRAME_SIDE` pixels.
* No interactions, ``oracle`` is empty and ``oracle_score`` is 0.0: a generic env has no
  privileged notion of what is interesting, so the oracle annotator cannot be used here.
"""

from __future__ import annotations

import importlib
import os
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from sensei.envs.base import AGENT_RES, ContractEnv, contract_info, resize
from sensei.errors import EnvError, did_you_mean

# pygame (classic-control rendering) otherwise opens an audio device it never uses, and
# prints ALSA errors on machines without one.
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

NAMES: tuple[str, ...] = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "Pendulum-v1")

MAX_VECTOR_DIMS = 64
MAX_FRAME_SIDE = 256


def make(name: str, max_steps: int | None = None, **kwargs: Any) -> GymContractEnv:
    """Build ``gym:<name>``; ``kwargs`` go to ``gymnasium.make``."""
    env_id = _registered_id(name)
    if max_steps is not None:
        kwargs["max_episode_steps"] = int(max_steps)
    with warnings.catch_warnings():
        # An unsupported render mode only warns in gymnasium; we raise below instead.
        warnings.filterwarnings("ignore", message=".*render_mode.*")
        try:
            env = gym.make(env_id, render_mode="rgb_array", **kwargs)
        except gym.error.Error as err:
            raise EnvError(f"cannot build gym:{name}: {err}") from err
    if "rgb_array" not in (env.unwrapped.metadata.get("render_modes") or ()):
        env.close()
        raise EnvError(f"gym:{name} does not support render_mode='rgb_array', which sensei needs "
                       "for its image observations; pick an env that renders to pixels")
    return GymContractEnv(env)


def _registered_id(name: str) -> str:
    module, _, env_id = name.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise EnvError(f"gym:{name}: cannot import {module!r} ({err})",
                           fix=f"put the folder that holds {module.replace('.', '/')}.py on PYTHONPATH, or pip install "
                               "its package") from err
    if env_id not in gym.registry:
        if module:
            raise EnvError(f"no gymnasium env registered as {env_id!r} after importing {module!r}"
                           f"{did_you_mean(env_id, gym.registry, prefix=f'gym:{module}:')}",
                           fix=f"check the id that {module} passes to gymnasium.register")
        raise EnvError(f"no gymnasium env registered as {env_id!r}{did_you_mean(env_id, gym.registry, prefix='gym:')}",
                       fix="for an env of your own write gym:MODULE:ID, where importing MODULE (on PYTHONPATH, or "
                           "installed) registers ID")
    return env_id


class GymContractEnv(ContractEnv):
    """A gymnasium env seen through its renders, with an empty oracle."""

    interaction_names = ()
    frame_names = ("main",)

    def __init__(self, env: gym.Env):
        #: The wrapped gymnasium env (built with ``render_mode="rgb_array"``).
        self.gym_env = env
        self.action_space = env.action_space
        spaces: dict[str, gym.Space] = {
            "image": gym.spaces.Box(0, 255, (AGENT_RES, AGENT_RES, 3), np.uint8)}
        obs_space = env.observation_space
        self._has_vector = (isinstance(obs_space, gym.spaces.Box)
                            and int(np.prod(obs_space.shape)) <= MAX_VECTOR_DIMS)
        if self._has_vector:
            spaces["vector"] = gym.spaces.Box(
                obs_space.low.astype(np.float32).ravel(), obs_space.high.astype(np.float32).ravel(),
                dtype=np.float32)
        self.observation_space = gym.spaces.Dict(spaces)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        raw_obs, _ = self.gym_env.reset(seed=seed, options=options)
        return self._observe(raw_obs)

    def step(self, action):
        raw_obs, reward, terminated, truncated, _ = self.gym_env.step(action)
        obs, info = self._observe(raw_obs)
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray:
        """The wrapped env's ``rgb_array`` render."""
        try:
            frame = self.gym_env.render()
        except gym.error.DependencyNotInstalled as err:
            raise EnvError(f"rendering {self.gym_env.spec.id} needs a missing package: {err}") from err
        return np.asarray(frame, dtype=np.uint8)

    def close(self) -> None:
        self.gym_env.close()

    def _observe(self, raw_obs) -> tuple[dict, dict]:
        frame = _cap_size(self.render(), MAX_FRAME_SIDE)  # (H, W, 3), longest side <= 256
        obs = {"image": resize(frame, AGENT_RES)}
        if self._has_vector:
            obs["vector"] = np.asarray(raw_obs, dtype=np.float32).ravel()
        return obs, contract_info({}, {}, 0.0, {"main": frame})


def _cap_size(image: np.ndarray, max_side: int) -> np.ndarray:
    """Shrink ``image`` keeping its aspect ratio so that its longest side is at most ``max_side``."""
    height, width = image.shape[:2]
    scale = max_side / max(height, width)
    if scale >= 1.0:
        return image
    return resize(image, (max(1, round(height * scale)), max(1, round(width * scale))))
