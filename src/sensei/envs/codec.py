"""The one conversion from the policy's normalised actions (what the replay stores) to env units."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from sensei.errors import SenseiError


class ActionCodec:
    """Policy actions <-> env actions for one action space.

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
