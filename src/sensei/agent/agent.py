"""The agent the loop talks to: acting, one fixed-shape train step, checkpoint state."""

from __future__ import annotations

import contextlib
import copy
from typing import Iterator

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sensei.agent.actor_critic import ActorCritic
from sensei.agent.behaviors import (ExplorationReward, reward_head_gradient, reward_sources, uses_disagreement,
                                    uses_semantic_reward)
from sensei.agent.ensemble import Ensemble
from sensei.agent.nets import LatentFeat
from sensei.agent.world_model import WorldModel
from sensei.config import Config, resolve_sizes
from sensei.errors import ConfigError, SenseiError

MODES = ("explore", "task", "eval")


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda if available else cpu; anything else as torch spells it."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"agent.device={name} but CUDA is not available here; use agent.device=cpu or auto")
    return device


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


class Agent:
    """DreamerV3 world model + Plan2Explore ensemble + behaviour actor-critic(s) (see sensei.agent)."""

    def __init__(self, obs_space: gym.spaces.Dict, act_space: gym.Space, cfg: Config):
        self.cfg = cfg = resolve_sizes(copy.deepcopy(cfg))
        agent_cfg, behavior_cfg = cfg.agent, cfg.behavior
        self.device = resolve_device(agent_cfg.device)
        if agent_cfg.threads is not None:
            torch.set_num_threads(agent_cfg.threads)
        self._check_obs_space(obs_space)
        self.act_space = act_space
        self.discrete, self.action_dim = self._action_layout(act_space)
        if not self.discrete:
            low = np.asarray(act_space.low, np.float64).reshape(-1)
            high = np.asarray(act_space.high, np.float64).reshape(-1)
            bounded = np.isfinite(low) & np.isfinite(high)
            low, high = np.where(bounded, low, -1.0), np.where(bounded, high, 1.0)
            self._action_low = torch.tensor(low, dtype=torch.float32, device=self.device)
            self._action_high = torch.tensor(high, dtype=torch.float32, device=self.device)

        vector_space = obs_space.spaces.get("vector")
        vector_dim = int(np.prod(vector_space.shape)) if vector_space is not None else 0
        vector_binary = bool(vector_space is not None and np.all(vector_space.low >= 0) and np.all(vector_space.high <= 1))
        heads = {"reward": reward_head_gradient(behavior_cfg)}
        if uses_semantic_reward(behavior_cfg):
            heads["r_sem"] = False
        for name in agent_cfg.task_heads:
            heads[str(name)] = False

        self.world_model = WorldModel(self.action_dim, agent_cfg, heads, vector_dim, vector_binary)
        feat_dim = self.world_model.feat_dim
        self.ensemble = (Ensemble(agent_cfg.ensemble_size, agent_cfg.deter + self.action_dim, agent_cfg.stoch,
                                  agent_cfg.classes, agent_cfg.ensemble_units, agent_cfg.ensemble_layers)
                         if uses_disagreement(behavior_cfg) else None)
        self.exploration_reward = ExplorationReward(behavior_cfg)
        sources = reward_sources(behavior_cfg)
        self.expl_ac = ActorCritic(feat_dim, self.action_dim, self.discrete, sources, agent_cfg) if sources else None
        wants_task = behavior_cfg.task_policy and behavior_cfg.name != "dreamer"
        self.task_ac = (ActorCritic(feat_dim, self.action_dim, self.discrete, ("reward",), agent_cfg)
                        if wants_task else None)
        self.nets = nn.ModuleDict({"world_model": self.world_model, "exploration_reward": self.exploration_reward})
        for name, module in (("ensemble", self.ensemble), ("expl_ac", self.expl_ac), ("task_ac", self.task_ac)):
            if module is not None:
                self.nets[name] = module
        self.nets.to(self.device)

        self.wm_opt = torch.optim.Adam(self.world_model.parameters(), lr=agent_cfg.model_lr, eps=agent_cfg.model_eps)
        self.ensemble_opt = (torch.optim.Adam(self.ensemble.parameters(), lr=agent_cfg.ensemble_lr,
                                              eps=agent_cfg.model_eps) if self.ensemble is not None else None)
        self.train_steps = 0
        self._update = torch.compile(self._update_impl) if agent_cfg.compile else self._update_impl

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

    def _to_env_action(self, action: Tensor) -> Tensor:
        """Policy action (one-hot, or [-1, 1]) -> the env's (N, A) float action."""
        if self.discrete:
            return action
        unit = (action.clamp(-1.0, 1.0) + 1.0) / 2.0
        return self._action_low + unit * (self._action_high - self._action_low)

    def _from_env_action(self, action: Tensor) -> Tensor:
        """Stored env action (B, T, A) -> the policy's normalised action."""
        if self.discrete:
            return action
        return (2.0 * (action - self._action_low) / (self._action_high - self._action_low) - 1.0).clamp(-1.0, 1.0)

    @property
    def heads(self) -> tuple[str, ...]:
        """Names of the world model's scalar heads, e.g. ("reward", "r_sem")."""
        return tuple(self.world_model.heads.keys())

    def _autocast(self) -> contextlib.AbstractContextManager:
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.agent.precision == "bf16")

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
        """Filter the new observations and pick actions: (N, A) float32 env actions and the next state.

        ``explore`` samples the exploration policy; ``task`` samples the task policy (the
        exploration policy when no task policy is trained); ``eval`` takes its mode.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        image = torch.as_tensor(obs["image"], device=self.device)
        vector = torch.as_tensor(obs["vector"], device=self.device).float() if self.world_model.vector_dim else None
        keep = (~torch.as_tensor(is_first, device=self.device, dtype=torch.bool)).float().unsqueeze(-1)  # (N, 1)
        rssm = self.world_model.rssm
        with self._autocast():
            embed = self.world_model.embed(image, vector)
            deter = rssm.dynamics(state["deter"] * keep, state["stoch"] * keep, state["action"] * keep)
            stoch = rssm.sample(rssm.posterior(deter, embed))
            action = self._policy_action(self.world_model.feat(deter, stoch), mode)
        env_action = self._to_env_action(action).float().cpu().numpy()
        return env_action, {"deter": deter.float(), "stoch": stoch.float(), "action": action}

    # -- training -----------------------------------------------------------------------------
    def _prepare(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        needed = ["image", "action", "reward", "is_first", "is_terminal"] + [h for h in self.heads if h != "reward"]
        if self.world_model.vector_dim:
            needed.append("vector")
        missing = [key for key in needed if key not in batch]
        if missing:
            raise SenseiError(f"train batch lacks {', '.join(missing)} (behaviour {self.cfg.behavior.name!r} "
                              f"needs {', '.join(needed)})")
        data = {key: batch[key].to(self.device, non_blocking=True) for key in needed}
        data["action"] = self._from_env_action(data["action"].float())
        data["is_first"] = data["is_first"].bool()
        data["is_terminal"] = data["is_terminal"].bool()
        return data

    def train_step(self, batch: dict[str, Tensor]) -> dict[str, float]:
        """One update of the world model, the ensemble and the actor-critic(s) on a (B, T) batch."""
        metrics = self._update(self._prepare(batch))
        self.train_steps += 1
        names = list(metrics)
        values = torch.stack([metrics[name].detach().float().reshape(()) for name in names]).cpu().tolist()
        return dict(zip(names, values))

    def _update_impl(self, data: dict[str, Tensor]) -> dict[str, Tensor]:
        cfg = self.cfg.agent
        with self._autocast():
            wm_loss, parts, post = self.world_model.loss(data)
        self.wm_opt.zero_grad(set_to_none=True)
        wm_loss.backward()
        metrics = {f"wm/{name}": value.detach() for name, value in parts.items()}
        metrics["wm/loss"] = wm_loss.detach()
        metrics["wm/grad_norm"] = nn.utils.clip_grad_norm_(self.world_model.parameters(), cfg.model_grad_clip)
        self.wm_opt.step()

        deter, stoch = post["deter"].detach(), post["stoch"].detach()  # (B, T, deter), (B, T, S*K)
        if self.ensemble is not None:
            # Pair (h_t, z_t, a_t) with z_{t+1}; a_t is stored with observation t+1.
            dense = torch.cat([deter[:, :-1], data["action"][:, 1:]], -1).flatten(0, 1)  # (B*(T-1), deter+A)
            stoch_index = self.ensemble.stoch_index(stoch[:, :-1]).flatten(0, 1)  # (B*(T-1), S)
            target = post["post_probs"][:, 1:].detach().flatten(0, 1)
            valid = ~data["is_first"][:, 1:].flatten()
            with self._autocast():
                ensemble_loss = self.ensemble.loss(dense, stoch_index, target, valid)
            self.ensemble_opt.zero_grad(set_to_none=True)
            ensemble_loss.backward()
            metrics["ensemble/loss"] = ensemble_loss.detach()
            metrics["ensemble/grad_norm"] = nn.utils.clip_grad_norm_(self.ensemble.parameters(), cfg.model_grad_clip)
            self.ensemble_opt.step()

        start = {"deter": deter.flatten(0, 1), "stoch": stoch.flatten(0, 1),
                 "cont": (~data["is_terminal"]).flatten().float()}
        if self.expl_ac is not None:
            metrics.update({f"expl/{k}": v for k, v in self._train_policy(self.expl_ac, start, True).items()})
        if self.task_ac is not None:
            metrics.update({f"task/{k}": v for k, v in self._train_policy(self.task_ac, start, False).items()})
        return metrics

    def _train_policy(self, ac: ActorCritic, start: dict[str, Tensor], exploration: bool) -> dict[str, Tensor]:
        """Imagine from every posterior state, score the sources, update ``ac``."""
        with frozen(self.world_model, self.ensemble), self._autocast():
            with torch.set_grad_enabled(ac.backprop):
                traj = self.imagine(ac, start)
                rewards = self.imagined_rewards(ac.sources, traj)
                returns = ac.returns(traj, rewards)
            if exploration:
                weights, metrics = self.exploration_reward.weights(rewards, returns)
            else:
                weights, metrics = {"reward": 1.0}, {}
            metrics.update(ac.update(traj, returns, weights))
        for name, reward in rewards.items():
            metrics[f"reward/{name}"] = reward.detach().float().mean()
        return metrics

    def imagine(self, ac: ActorCritic, start: dict[str, Tensor]) -> dict[str, Tensor | LatentFeat]:
        """Roll the prior forward ``horizon`` steps under ``ac``'s actor (trajectory layout of actor_critic).

        Without gradients (REINFORCE actors) the features are :class:`LatentFeat`, which every
        head reads as cheaply as dense ones; a dynamics-backprop actor gets dense features.
        """
        rssm, horizon, classes = self.world_model.rssm, self.cfg.agent.horizon, self.cfg.agent.classes
        deter, stoch = start["deter"], start["stoch"]  # (N, deter), (N, S*K)

        def features(deter: Tensor, stoch: Tensor) -> Tensor | LatentFeat:
            if ac.backprop:
                return self.world_model.feat(deter, stoch)
            return LatentFeat.from_dense(deter, stoch, classes)

        feats = [features(deter, stoch)]
        actions, entropies = [], []
        for _ in range(horizon):
            # The actor sees stop-gradient states; dynamics gradients reach it through its action.
            action, entropy = ac.actor.sample(feats[-1].detach(), with_entropy=ac.backprop)
            deter = rssm.dynamics(deter, stoch, action.to(stoch.dtype))
            stoch = rssm.sample(rssm.prior(deter))
            feats.append(features(deter, stoch))
            actions.append(action)
            entropies.append(entropy)
        if ac.backprop:
            feat = torch.stack(feats)  # (H+1, N, F)
        else:
            feat = LatentFeat(torch.stack([f.deter for f in feats]), torch.stack([f.index for f in feats]), classes)
        cont = self.world_model.continuation(feat[1:])  # (H, N)
        reach = torch.cat([start["cont"].unsqueeze(0), self.cfg.agent.discount * cont[:-1].detach()])
        traj = {"feat": feat, "action": torch.stack(actions), "cont": cont, "weight": torch.cumprod(reach, 0)}
        if ac.backprop:
            traj["entropy"] = torch.stack(entropies)
        return traj

    def imagined_rewards(self, sources: tuple[str, ...], traj: dict[str, Tensor | LatentFeat]) -> dict[str, Tensor]:
        """{source: (H, N)} rewards of the imagined transitions s_t -> s_{t+1}.

        Head rewards are read at s_{t+1}; r_dis from (h_t, z_t, a_t). r_dis is computed without
        gradient except for a dynamics-backprop actor, where it reaches the action through h_t and a_t.
        """
        rewards = {}
        for name in sources:
            if name == "r_dis":
                feat = traj["feat"][:-1]
                if isinstance(feat, LatentFeat):
                    deter, stoch_index = feat.deter, feat.index  # (H, N, deter), (H, N, S)
                else:
                    deter = feat[..., :self.cfg.agent.deter]
                    stoch_index = self.ensemble.stoch_index(feat[..., self.cfg.agent.deter:])
                action = traj["action"]
                with torch.set_grad_enabled(torch.is_grad_enabled() and action.requires_grad):
                    dense = torch.cat([deter, action.to(deter.dtype)], -1).flatten(0, 1)
                    r_dis = self.ensemble.disagreement(dense, stoch_index.flatten(0, 1))
                rewards[name] = r_dis.view(action.shape[:2])
            else:
                rewards[name] = self.world_model.predict(name, traj["feat"][1:])
        return rewards

    def disagreement(self, deter: Tensor, stoch: Tensor, action: Tensor) -> Tensor:
        """Ensemble disagreement r_dis of (h_t, z_t, a_t): (N, deter), (N, S*K) one-hot, (N, A) -> (N,)."""
        if self.ensemble is None:
            raise SenseiError(f"behaviour {self.cfg.behavior.name!r} has no ensemble; use p2e, sensei or fixed")
        dense = torch.cat([deter, action.to(deter.dtype)], -1)
        return self.ensemble.disagreement(dense, self.ensemble.stoch_index(stoch))

    # -- checkpoints --------------------------------------------------------------------------
    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        opts = {"world_model": self.wm_opt}
        if self.ensemble_opt is not None:
            opts["ensemble"] = self.ensemble_opt
        return opts

    def checkpoint_state(self) -> dict:
        """Everything needed to resume: weights, buffers (normalisers, quantile EMA), optimizer states, counters."""
        state = {
            "nets": self.nets.state_dict(),
            "optimizers": {name: opt.state_dict() for name, opt in self._optimizers().items()},
            "train_steps": self.train_steps,
        }
        for name, ac in (("expl_ac", self.expl_ac), ("task_ac", self.task_ac)):
            if ac is not None:
                state["optimizers"][name] = ac.optimizer_states()
        return state

    def load_checkpoint_state(self, state: dict) -> None:
        """Restore :meth:`checkpoint_state` output from an agent built with the same config."""
        try:
            self.nets.load_state_dict(state["nets"])
        except RuntimeError as err:
            first_line = str(err).splitlines()[0]
            raise SenseiError(f"checkpoint does not match this agent's config ({first_line}); resume with the "
                              "config saved in the run folder") from err
        for name, opt in self._optimizers().items():
            opt.load_state_dict(state["optimizers"][name])
        for name, ac in (("expl_ac", self.expl_ac), ("task_ac", self.task_ac)):
            if ac is not None:
                ac.load_optimizer_states(state["optimizers"][name])
        self.train_steps = int(state["train_steps"])

    def parameter_count(self) -> dict[str, int]:
        """Trainable parameters per component."""
        return {name: sum(p.numel() for p in module.parameters()) for name, module in self.nets.items()}
