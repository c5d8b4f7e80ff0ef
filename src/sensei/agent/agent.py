"""The agent the loop talks to: acting, one fixed-shape train step, save / load."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sensei.agent.actor_critic import ActorCritic
from sensei.agent.behaviors import (
    ExplorationReward,
    imagined_rewards,
)
from sensei.agent.compiled import decide, step_functions
from sensei.agent.ensemble import Ensemble, transition_pairs
from sensei.agent.optim import Optimizer
from sensei.agent.precision import choose_precision
from sensei.agent.world_model import WorldModel
from sensei.config import Config, from_dict, to_dict
from sensei.config.behaviors import behavior_spec, reward_head_gradient, reward_sources
from sensei.config.variants import resolve_variant
from sensei.errors import SenseiError
from sensei.utils import atomic_torch_save, resolve_device

MODES = ("explore", "task", "eval")
SAVE_FORMAT = "sensei.agent/1"


@contextlib.contextmanager
def frozen(*modules: nn.Module | None) -> Iterator[None]:
    """Parameters of ``modules`` do not collect gradients inside the block (for actor backprop)."""
    params = [p for m in modules if m is not None for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


@contextlib.contextmanager
def low_precision_weights(dtype: torch.dtype | None, *modules: nn.Module | None) -> Iterator[None]:
    """Inside the block, the matmul weights of the (frozen) ``modules`` are ``dtype`` copies, cast once.

    Under bf16 autocast every linear layer casts its fp32 weight at every call: in imagination
    that is 15 casts per weight per update for weights that do not change. Swapping in one bf16
    copy each for the block gives autocast nothing to cast (the same bf16 values, so the same
    results); the fp32 masters and the optimiser state are untouched and put back on exit.
    Only the parameters autocast would cast are swapped (linear/conv weights and biases, the
    ensemble's matmul weights), not embeddings or norms, which run in fp32. ``dtype`` None or
    float32: nothing to do.
    """
    swapped: list[tuple[nn.Parameter, Tensor]] = []
    if dtype is not None and dtype != torch.float32:
        for module in modules:
            for sub in module.modules() if module is not None else ():
                if isinstance(sub, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
                    params = [sub.weight, sub.bias]
                elif hasattr(sub, "matmul_parameters"):
                    params = sub.matmul_parameters()
                else:
                    continue
                for p in params:
                    if p is not None and p.dtype == torch.float32 and not p.requires_grad:
                        swapped.append((p, p.data))
                        p.data = p.data.to(dtype)
    try:
        yield
    finally:
        for p, data in swapped:
            p.data = data


def imagination_starts(deter: Tensor, stoch: Tensor, is_terminal: Tensor, last: int = 0) -> dict[str, Tensor]:
    """The posterior states imagination starts from: every step of the (B, T) batch, or with ``last`` > 0 the
    last ``last`` steps of each sequence only (DreamerV3's ``imag_last``: B * last starts instead of B * T)."""
    if last:
        deter, stoch, is_terminal = deter[:, -last:], stoch[:, -last:], is_terminal[:, -last:]
    return {"deter": deter.flatten(0, 1), "stoch": stoch.flatten(0, 1), "cont": (~is_terminal).flatten().float()}


class Agent:
    """DreamerV3 world model + Plan2Explore ensemble + behaviour actor-critic(s) (see sensei.agent).

    The agent owns every optimiser (:attr:`optimizers`, one per parameter group), so its
    checkpoint state is one dict of modules and one dict of optimiser states. ``planned_updates``
    (the run's length in updates, from the loop) is what ``agent.compile=auto`` decides by.
    """

    def __init__(self, obs_space: gym.spaces.Dict, act_space: gym.Space, cfg: Config,
                 planned_updates: int | None = None):
        self.cfg = cfg = resolve_variant(copy.deepcopy(cfg))
        agent_cfg, behavior_cfg = cfg.agent, cfg.behavior
        self.device = resolve_device(agent_cfg.device)
        if agent_cfg.threads is not None:
            torch.set_num_threads(agent_cfg.threads)
        self.precision = choose_precision(agent_cfg.precision, self.device)  # auto -> fp32 | bf16, with why
        self._check_obs_space(obs_space)
        self.obs_space, self.act_space = obs_space, act_space
        self.discrete, self.action_dim = self._action_layout(act_space)

        vector_space = obs_space.spaces.get("vector")
        vector_dim = int(np.prod(vector_space.shape)) if vector_space is not None else 0
        vector_binary = bool(vector_space is not None and np.all(vector_space.low >= 0)
                             and np.all(vector_space.high <= 1))
        cell_space = obs_space.spaces.get("cells")  # symbolic observations: (rows, cols, vocabulary size)
        cells = (*cell_space.shape, int(np.max(cell_space.high)) + 1) if cell_space is not None else None
        spec, sources = behavior_spec(behavior_cfg.name), reward_sources(behavior_cfg)
        heads = {"reward": reward_head_gradient(behavior_cfg)}
        if spec.needs_motif:
            heads["r_sem"] = False
        for name in agent_cfg.task_heads:
            heads[str(name)] = False

        self.world_model = WorldModel(self.action_dim, agent_cfg, heads, vector_dim, vector_binary, cells)
        feat_dim = self.world_model.feat_dim
        self.ensemble = (Ensemble(agent_cfg.ensemble_size, agent_cfg.deter + self.action_dim, agent_cfg.stoch,
                                  agent_cfg.classes, agent_cfg.ensemble_units, agent_cfg.ensemble_layers,
                                  behavior_cfg.r_dis) if "r_dis" in sources else None)
        self.exploration_reward = ExplorationReward(behavior_cfg)
        # A policy whose only source is the task reward already is the task policy (agent.entropy, agent.unimix);
        # an exploration policy takes behavior.entropy and behavior.unimix where they are set.
        explores = sources != ("reward",)
        own = {key: value for key, value in (("entropy", behavior_cfg.entropy), ("unimix", behavior_cfg.unimix))
               if value is not None}
        expl_cfg = dataclasses.replace(agent_cfg, **own) if own and explores else agent_cfg
        self.expl_ac = ActorCritic(feat_dim, self.action_dim, self.discrete, sources, expl_cfg) if sources else None
        wants_task = behavior_cfg.task_policy and explores
        self.task_ac = (ActorCritic(feat_dim, self.action_dim, self.discrete, ("reward",), agent_cfg)
                        if wants_task else None)
        self.nets = nn.ModuleDict({"world_model": self.world_model, "exploration_reward": self.exploration_reward})
        for name, module in (("ensemble", self.ensemble), ("expl_ac", self.expl_ac), ("task_ac", self.task_ac)):
            if module is not None:
                self.nets[name] = module
        self.nets.to(self.device)

        self.optimizers: dict[str, Optimizer] = {"world_model": Optimizer(
            self.world_model.parameters(), agent_cfg.model_lr, agent_cfg.model_eps, agent_cfg.model_grad_clip)}
        if self.ensemble is not None:
            self.optimizers["ensemble"] = Optimizer(self.ensemble.parameters(), agent_cfg.ensemble_lr,
                                                    agent_cfg.ensemble_eps, agent_cfg.ensemble_grad_clip)
        for name, ac in (("expl_ac", self.expl_ac), ("task_ac", self.task_ac)):
            if ac is not None:
                self.optimizers.update({f"{name}.{part}": opt for part, opt in ac.optimizers().items()})
        self.train_steps = 0
        wanted, self.compile_reason = decide(agent_cfg.compile, self.device, planned_updates,
                                             agent_cfg.compile_min_updates)
        actor_critics = {name: ac for name, ac in (("expl_ac", self.expl_ac), ("task_ac", self.task_ac))
                         if ac is not None}
        self.steps = step_functions(self.world_model, self.ensemble, actor_critics,
                                    tuple(agent_cfg.compile_pieces) if wanted else (), agent_cfg.compile_cache,
                                    self.device)

    @property
    def compiled(self) -> tuple[str, ...]:
        """The pieces of the train step that run compiled (:data:`sensei.agent.compiled.PIECES`)."""
        return self.steps.compiled

    # -- spaces -------------------------------------------------------------------------------
    @staticmethod
    def _check_obs_space(obs_space: gym.Space) -> None:
        if not isinstance(obs_space, gym.spaces.Dict) or "image" not in obs_space.spaces:
            raise SenseiError("the agent needs a Dict observation space with an 'image' key (see sensei.envs.base)")
        if tuple(obs_space["image"].shape) != (64, 64, 3):
            raise SenseiError(f"obs['image'] must be 64x64x3 uint8, got shape {obs_space['image'].shape}; "
                              "resize it in the env (sensei.envs.base.resize)")

    @staticmethod
    def _action_layout(act_space: gym.Space) -> tuple[bool, int]:
        if isinstance(act_space, gym.spaces.Discrete):
            return True, int(act_space.n)
        if isinstance(act_space, gym.spaces.Box):
            return False, int(np.prod(act_space.shape))
        raise SenseiError(f"unsupported action space {act_space}: use Discrete or Box")

    @property
    def heads(self) -> tuple[str, ...]:
        """Names of the world model's scalar heads, e.g. ("reward", "r_sem")."""
        return tuple(self.world_model.heads.keys())

    def _autocast(self) -> contextlib.AbstractContextManager:
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.precision.precision == "bf16")

    # -- acting -------------------------------------------------------------------------------
    def initial_state(self, batch_size: int) -> dict[str, Tensor]:
        """The policy state of ``batch_size`` envs before their first step."""
        deter, stoch = self.world_model.rssm.initial(batch_size, self.device)
        return {"deter": deter, "stoch": stoch, "action": torch.zeros(batch_size, self.action_dim, device=self.device)}

    def _random_action(self, batch: int) -> Tensor:
        if self.discrete:
            return F.one_hot(torch.randint(self.action_dim, (batch,), device=self.device), self.action_dim).float()
        return torch.rand(batch, self.action_dim, device=self.device) * 2.0 - 1.0

    def _policy_action(self, feat: Tensor, mode: str) -> Tensor:
        if mode == "explore":
            ac = self.expl_ac
        else:
            ac = self.task_ac if self.task_ac is not None else self.expl_ac
        if ac is None:
            return self._random_action(feat.shape[0])
        if mode == "eval":
            return ac.actor.mode(feat).float()
        return ac.actor.sample(feat)[0].float()

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], is_first: np.ndarray, state: dict[str, Tensor],
            mode: str = "explore") -> tuple[np.ndarray, dict[str, Tensor]]:
        """Filter the new observations and pick actions: (N, A) float32 policy actions and the next state.

        Actions are the policy's normalised ones (one-hot for Discrete, [-1, 1] for Box), as the
        replay stores them; :class:`sensei.envs.codec.ActionCodec` converts them to env units.
        ``explore`` samples the exploration policy; ``task`` samples the task policy (the
        exploration policy when no task policy is trained); ``eval`` takes its mode.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        wm = self.world_model
        inputs = {key: torch.as_tensor(obs[key], device=self.device)
                  for key in (wm.obs_key, *(("vector",) if wm.vector_dim else ()))}
        keep = (~torch.as_tensor(is_first, device=self.device, dtype=torch.bool)).float().unsqueeze(-1)  # (N, 1)
        rssm = self.world_model.rssm
        # Always fp32, also with agent.precision=bf16: a batch of a few envs is far too small for the
        # matrix units, and autocast's casts of every weight made a step ~1.8x slower
        # (an A/B on a loaded machine; benchmarks/README.md).
        embed = wm.embed(inputs)
        deter = rssm.dynamics(state["deter"] * keep, state["stoch"] * keep, state["action"] * keep)
        stoch = rssm.sample(rssm.posterior(deter, embed))
        action = self._policy_action(self.world_model.feat(deter, stoch), mode)
        return action.float().cpu().numpy(), {"deter": deter.float(), "stoch": stoch.float(), "action": action}

    # -- training -----------------------------------------------------------------------------
    def _prepare(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        needed = [self.world_model.obs_key, "action", "reward", "is_first", "is_terminal"]
        needed += [h for h in self.heads if h != "reward"]
        if self.world_model.vector_dim:
            needed.append("vector")
        missing = [key for key in needed if key not in batch]
        if missing:
            raise SenseiError(f"train batch lacks {', '.join(missing)} (behaviour {self.cfg.behavior.name!r} "
                              f"needs {', '.join(needed)})")
        data = {key: batch[key].to(self.device, non_blocking=True) for key in needed}
        data["action"] = data["action"].float()
        data["is_first"] = data["is_first"].bool()
        data["is_terminal"] = data["is_terminal"].bool()
        return data

    def train_step(self, batch: dict[str, Tensor]) -> dict[str, float]:
        """One update of the world model, the ensemble and the actor-critic(s) on a (B, T) batch."""
        metrics = self._update_impl(self._prepare(batch))
        self.train_steps += 1
        names = list(metrics)
        values = torch.stack([metrics[name].detach().float().reshape(()) for name in names]).cpu().tolist()
        return dict(zip(names, values))

    def _update_impl(self, data: dict[str, Tensor]) -> dict[str, Tensor]:
        with self._autocast():
            wm_loss, parts, post = self.steps.world_model_loss(data)
        metrics = {f"wm/{name}": value.detach() for name, value in parts.items()}
        metrics["wm/loss"] = wm_loss.detach()
        metrics["wm/grad_norm"] = self.optimizers["world_model"].step(wm_loss)

        deter, stoch = post["deter"].detach(), post["stoch"].detach()  # (B, T, deter), (B, T, S*K)
        if self.ensemble is not None:
            pairs = transition_pairs(deter, stoch, data["action"], data["is_first"])
            with self._autocast():
                ensemble_loss = self.steps.ensemble_loss(pairs["dense"], self.ensemble.stoch_index(pairs["stoch"]),
                                                   pairs["target"], pairs["valid"])
            metrics["ensemble/loss"] = ensemble_loss.detach()
            metrics["ensemble/grad_norm"] = self.optimizers["ensemble"].step(ensemble_loss)

        start = imagination_starts(deter, stoch, data["is_terminal"], self.cfg.agent.imag_last)
        wm = self.world_model
        # Both policies imagine in the same frozen world model: its bf16 copies are made once per update.
        with frozen(wm, self.ensemble), low_precision_weights(
                torch.bfloat16 if self.precision.precision == "bf16" else None,
                wm.rssm, wm.heads, wm.cont_head, self.ensemble):  # what imagination reads
            for name, ac, exploration in (("expl", self.expl_ac, True), ("task", self.task_ac, False)):
                if ac is not None:
                    policy_metrics = self._train_policy(f"{name}_ac", ac, start, exploration)
                    metrics.update({f"{name}/{k}": v for k, v in policy_metrics.items()})
        return metrics

    def _train_policy(self, name: str, ac: ActorCritic, start: dict[str, Tensor],
                      exploration: bool) -> dict[str, Tensor]:
        """Imagine from every posterior state, score the sources, update ``ac`` (the world model and
        the ensemble frozen by the caller)."""
        with self._autocast():
            with torch.set_grad_enabled(ac.backprop):
                traj = self.steps.imagine(ac.actor, start, ac.backprop,
                                          cont_mode=self.cfg.behavior.continuation == "mode")
                rewards = imagined_rewards(ac.sources, self.world_model, self.ensemble, traj)
                returns = self.steps.returns[name](traj, rewards)
            if exploration:
                weights, metrics = self.exploration_reward.weights(rewards, returns)
            else:
                weights, metrics = {"reward": 1.0}, {}
            metrics.update(ac.update(traj, returns, weights, self.optimizers[f"{name}.actor"],
                                     self.optimizers[f"{name}.critic"], self.steps.actor_loss[name],
                                     self.steps.critic_loss[name]))
        for source, reward in rewards.items():
            metrics[f"reward/{source}"] = reward.detach().float().mean()
            metrics[f"reward_std/{source}"] = reward.detach().float().std()
        return metrics

    # -- checkpoints --------------------------------------------------------------------------
    @torch.no_grad()
    def disagreement(self, deter: Tensor, stoch: Tensor, action: Tensor) -> Tensor:
        """Ensemble disagreement r_dis of (h_t, z_t, a_t): (N, deter), (N, S*K) one-hot, (N, A) -> (N,)."""
        if self.ensemble is None:
            raise SenseiError(f"behaviour {self.cfg.behavior.name!r} has no ensemble; use p2e, sensei or fixed")
        dense = torch.cat([deter, action.to(deter.dtype)], -1)
        return self.ensemble.disagreement(dense, self.ensemble.stoch_index(stoch))

    def checkpoint_state(self) -> dict:
        """Everything needed to resume: weights, buffers (normalisers, quantile EMA), optimiser states, counters."""
        return {"nets": self.nets.state_dict(),
                "optimizers": {name: opt.state_dict() for name, opt in self.optimizers.items()},
                "train_steps": self.train_steps}

    def load_checkpoint_state(self, state: dict) -> None:
        """Restore :meth:`checkpoint_state` output from an agent built with the same config."""
        try:
            self.nets.load_state_dict(state["nets"])
        except RuntimeError as err:
            first_line = str(err).splitlines()[0]
            raise SenseiError(f"checkpoint does not match this agent's config ({first_line}); resume with the "
                              "config saved in the run folder") from err
        missing = sorted(set(self.optimizers) - set(state["optimizers"]))
        if missing:
            raise SenseiError(f"checkpoint lacks the optimiser state of {', '.join(missing)}; it was written by "
                              "another version of sensei or config; resume with the config saved in the run folder")
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][name])
        self.train_steps = int(state["train_steps"])

    def save(self, path: str | os.PathLike) -> None:
        """Write the agent (config, spaces, weights, optimisers, counters) to one file, atomically."""
        payload = {"format": SAVE_FORMAT, "config": to_dict(self.cfg), "obs_space": self.obs_space,
                   "act_space": self.act_space, "state": self.checkpoint_state()}
        atomic_torch_save(path, payload)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | None = None) -> Agent:
        """Rebuild an agent written by :meth:`save` (optionally on another ``device``, e.g. "cpu"). A run's
        agent (from its checkpoint) is :func:`sensei.trained.agent_from`'s."""
        if not os.path.exists(path):
            raise SenseiError(f"no saved agent at {path}; write one with Agent.save(path)")
        payload = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(payload, dict) or payload.get("format") != SAVE_FORMAT:
            raise SenseiError(f"{path} is not an agent written by Agent.save (format {SAVE_FORMAT})")
        cfg = from_dict(payload["config"])
        if device is not None:
            cfg.agent.device = device
        return cls.from_state(payload["obs_space"], payload["act_space"], cfg, payload["state"])

    @classmethod
    def from_state(cls, obs_space: gym.spaces.Dict, act_space: gym.Space, cfg: Config, state: dict) -> Agent:
        """An agent built for ``cfg`` with :meth:`checkpoint_state` output ``state`` restored into it."""
        agent = cls(obs_space, act_space, cfg)
        agent.load_checkpoint_state(state)
        return agent

    def parameter_count(self) -> dict[str, int]:
        """Trainable parameters per component."""
        return {name: sum(p.numel() for p in module.parameters()) for name, module in self.nets.items()}
