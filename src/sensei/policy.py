"""A trained run's policy as an object, in the style of Stable-Baselines3::

    policy = sensei.load_policy("runs/demo/explore/sensei-s0", which="explore")
    env = policy.make_env()
    obs, info = env.reset(seed=0)
    action, state = policy.predict(obs)                   # the env's own action (an int, or a Box array)
    obs, reward, terminated, truncated, info = env.step(action)
    action, state = policy.predict(obs, state)            # the world model's recurrent state carries over

``predict`` takes one observation (a dict as the env returns it) or a batch of them (every array
with a leading batch axis) and returns actions in the env's units, converted from the agent's
normalised actions by :class:`sensei.envs.codec.ActionCodec`. ``state=None`` (or ``episode_start=True``
for an env) starts a fresh episode. ``which="task"`` is the task policy (the exploration policy
where the run trained none, as ``sensei eval --policy task`` does); ``which="explore"`` the
exploration policy. ``deterministic=True`` takes the policy's mode, otherwise it is sampled.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sensei.errors import SenseiError

if TYPE_CHECKING:
    import gymnasium as gym

    from sensei.agent import Agent
    from sensei.config import Config

WHICH = ("task", "explore")


class Policy:
    """A run's acting policy: :meth:`predict` maps observations to env actions (see the module docstring)."""

    def __init__(self, agent: Agent, cfg: Config, which: str = "task", run_dir: str | os.PathLike[str] | None = None,
                 counters: dict[str, int] | None = None):
        from sensei.envs.codec import ActionCodec

        if which not in WHICH:
            raise SenseiError(f"which must be one of {', '.join(WHICH)}, got {which!r}")
        self.agent, self.cfg, self.which = agent, cfg, which
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.counters = dict(counters or {})  # env_steps / updates / episodes of the checkpoint
        self.observation_space, self.action_space = agent.obs_space, agent.act_space
        self.codec = ActionCodec(agent.act_space)

    @property
    def has_task_policy(self) -> bool:
        """Whether the run trained a task policy (else ``which="task"`` acts with the exploration one)."""
        return self.agent.task_ac is not None

    def make_env(self, **kwargs: Any) -> gym.Env[Any, Any]:
        """A fresh env of the run's config (``kwargs`` override its constructor arguments); close it after use."""
        from sensei.envs import make_env  # gymnasium: loaded when an env is made, not on `import sensei`

        env = self.cfg.env
        made: gym.Env[Any, Any] = make_env(env.id, **{"max_steps": env.max_steps, "obs": env.obs, **env.kwargs,
                                                      **kwargs})
        return made

    def predict(self, observation: dict[str, np.ndarray], state: dict[str, Any] | None = None,
                episode_start: bool | np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, dict[str, Any]]:
        """``(action, state)`` for ``observation`` (one env's dict, or a batch); pass ``state`` back in on
        the next step. ``state=None`` or ``episode_start`` true starts a new episode."""
        import torch

        single = self._check_observation(observation)
        obs = {k: np.array(v)[None] if single else np.array(v) for k, v in observation.items()}  # writable copies
        n = obs["image"].shape[0]
        if state is None:
            state, first = self.agent.initial_state(n), np.ones(n, bool)
        else:
            first = np.zeros(n, bool) if episode_start is None else np.broadcast_to(
                np.asarray(episode_start, bool), (n,)).copy()
        if self.which == "task":
            mode = "eval" if deterministic else "task"
        else:
            mode = "explore"
        actions, state = self.agent.act(obs, first, state, mode=mode)
        if self.which == "explore" and deterministic and self.agent.expl_ac is not None:
            with torch.no_grad():  # the exploration policy's mode (the agent's "eval" mode is the task policy's)
                feat = self.agent.world_model.feat(state["deter"], state["stoch"])
                mode_action = self.agent.expl_ac.actor.mode(feat).float()
            state = {**state, "action": mode_action}
            actions = mode_action.cpu().numpy()
        env_actions = [self.codec.to_env(a) for a in actions]
        if single:
            return env_actions[0], state
        return (np.asarray(env_actions) if self.codec.discrete else np.stack(env_actions)), state

    def _check_observation(self, observation: Any) -> bool:
        """Whether ``observation`` is one env's (True) or a batch (False); a SenseiError naming the expected
        keys and shapes when it is neither (e.g. the raw image of the user's own env)."""
        spaces = dict(getattr(self.observation_space, "spaces", {}))
        expected = ", ".join(f"{key!r}: {getattr(space, 'dtype', '')} {tuple(space.shape or ())}"
                             for key, space in spaces.items())
        fix = ("pass what the env of policy.make_env() returns (sensei's own observation dict, not the wrapped "
               "env's raw observation or frame), one at a time or stacked on a leading batch axis")
        if not hasattr(observation, "keys"):
            shape = f" of shape {np.shape(observation)}" if np.ndim(observation) else ""
            raise SenseiError(f"predict takes an observation dict {{{expected}}}, got a "
                              f"{type(observation).__name__}{shape}", fix=fix)
        missing = [key for key in spaces if key not in observation]
        if missing:
            raise SenseiError(f"the observation has no {', '.join(map(repr, missing))} (keys: "
                              f"{sorted(observation.keys())}); predict takes {{{expected}}}", fix=fix)
        singles = set()
        for key, space in spaces.items():
            shape, want = np.shape(observation[key]), tuple(space.shape or ())
            if shape != want and shape[1:] != want:
                raise SenseiError(f"observation {key!r} has shape {shape}, expected {want} (one step) or "
                                  f"(N, {', '.join(map(str, want))}) (a batch); predict takes {{{expected}}}", fix=fix)
            singles.add(shape == want)
        if len(singles) > 1:
            shapes = {key: np.shape(observation[key]) for key in spaces}
            raise SenseiError(f"the observation mixes one step and a batch ({shapes})", fix=fix)
        return singles.pop() if singles else True

    def __repr__(self) -> str:
        steps = self.counters.get("env_steps")
        where = f" of {self.run_dir}" if self.run_dir else ""
        return (f"Policy({self.which}{where}: {self.cfg.behavior.name} on {self.cfg.env.id}, size {self.cfg.agent.size}"
                + (f", {steps} env steps" if steps is not None else "") + ")")


def load_policy(path: str | os.PathLike[str], which: str = "task", device: str | None = "auto") -> Policy:
    """The policy of a trained run: ``path`` is a run folder (its latest readable checkpoint is read,
    ``checkpoints/latest.pt`` else ``previous.pt``), a run's checkpoint file, or a file written by
    :meth:`sensei.Agent.save` (:func:`sensei.trained.agent_from` reads each). ``device``: where the agent
    acts (auto: cuda when available; None: the run's ``agent.device``)."""
    from sensei.trained import agent_from  # torch: loaded when a policy is, not on `import sensei`

    if which not in WHICH:
        raise SenseiError(f"which must be one of {', '.join(WHICH)}, got {which!r}")
    trained = agent_from(path, device=device)
    return Policy(trained.agent, trained.cfg, which, run_dir=trained.run_dir, counters=trained.counters)
