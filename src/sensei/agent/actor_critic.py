"""Actor-critic in imagination (DreamerV3 2023) with one twohot critic per reward source.

Trajectory layout (``traj`` dicts): ``feat`` (H+1, N, F) for the imagined states s_0..s_H,
``action`` (H, N, A) with a_t taken in s_t, ``cont`` (H, N) the continue probability of
s_1..s_H, ``weight`` (H, N) the discounted probability of reaching s_0..s_{H-1}, and, for
dynamics-backprop actors, ``entropy`` (H, N). Rewards per source are (H, N), r[t] belonging
to the transition s_t -> s_{t+1}.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import Tensor, nn

from sensei.agent.distributions import (
    TwoHot,
    bounded_normal,
    categorical_entropy,
    mode_onehot,
    sample_onehot,
    unimix_logits,
    unimix_probs,
)
from sensei.agent.nets import MLP, lerp_params_
from sensei.agent.optim import Optimizer
from sensei.config import AgentConfig


def lambda_return(rewards: Tensor, conts: Tensor, values: Tensor, discount: float, lambda_: float) -> Tensor:
    """TD(lambda) returns (DreamerV3 eq. "R^lambda"): R_t = r_t + g c_t ((1 - l) v_{t+1} + l R_{t+1}), R_H = v_H.

    rewards, conts: (H, N) of the transitions s_t -> s_{t+1}; values: (H+1, N) of s_0..s_H
    -> (H, N) returns of s_0..s_{H-1}.
    """
    discounts = discount * conts
    next_return = values[-1]
    returns = []
    for t in reversed(range(rewards.shape[0])):
        next_return = rewards[t] + discounts[t] * ((1.0 - lambda_) * values[t + 1] + lambda_ * next_return)
        returns.append(next_return)
    return torch.stack(returns[::-1])


class ReturnNormalizer(nn.Module):
    """DreamerV3 return scale: EMA of the low/high percentiles of returns, S = max(1, high - low).

    Both percentiles start at 0 and follow ``x <- decay * x + (1 - decay) * percentile``.
    """

    def __init__(self, low: float = 5.0, high: float = 95.0, decay: float = 0.99):
        super().__init__()
        self.decay = decay
        self.register_buffer("quantiles", torch.tensor([low / 100.0, high / 100.0]), persistent=False)
        self.register_buffer("low", torch.zeros(()))
        self.register_buffer("high", torch.zeros(()))

    @torch.no_grad()
    def update(self, returns: Tensor) -> None:
        """Fold this batch's percentiles of ``returns`` into the EMA."""
        low, high = torch.quantile(returns.detach().flatten().float(), self.quantiles)
        self.low.lerp_(low, 1.0 - self.decay)
        self.high.lerp_(high, 1.0 - self.decay)

    def scale(self) -> Tensor:
        """max(1, high - low): returns are divided by this, never scaled up."""
        return torch.clamp(self.high - self.low, min=1.0)


def combine_advantages(advantages: dict[str, Tensor], weights: dict[str, float | Tensor]) -> Tensor:
    """The actor's advantage: sum over sources of weight_source * normalised advantage_source.

    Weights are scalars or per-step tensors broadcastable to the advantages (H, N).
    """
    return sum(weights[name] * adv for name, adv in advantages.items())


def advantage_balance(advantages: dict[str, Tensor], weights: dict[str, float | Tensor]) -> dict[str, Tensor]:
    """How much each source moves the actor: ``adv_abs/<src>`` mean |weight x normalised advantage| and
    ``adv_share/<src>`` its share of the sum over sources (all shares 0 when every term is 0)."""
    size = {name: (weights[name] * adv).detach().abs().float().mean() for name, adv in advantages.items()}
    total = torch.stack(list(size.values())).sum().clamp(min=1e-12)
    metrics = {f"adv_abs/{name}": value for name, value in size.items()}
    metrics.update({f"adv_share/{name}": value / total for name, value in size.items()})
    return metrics


class Actor(nn.Module):
    """pi(a | s): one-hot categorical with unimix (discrete) or bounded normal in [-1, 1] (continuous)."""

    def __init__(self, feat_dim: int, action_dim: int, discrete: bool, cfg: AgentConfig):
        super().__init__()
        self.discrete, self.unimix = discrete, cfg.unimix
        self.net = MLP(feat_dim, cfg.units, cfg.layers, action_dim if discrete else 2 * action_dim)

    def sample(self, feat: Tensor, with_entropy: bool = False) -> tuple[Tensor, Tensor | None]:
        """A sampled action (reparameterised, clipped to [-1, 1] straight-through, if continuous) [and its entropy]."""
        raw = self.net(feat)
        if self.discrete:
            if with_entropy:
                log_probs = unimix_logits(raw, self.unimix)
                return sample_onehot(log_probs.exp()).detach(), categorical_entropy(log_probs)
            return sample_onehot(unimix_probs(raw, self.unimix)).detach(), None
        dist = bounded_normal(raw)
        action = dist.rsample()
        action = action + (action.clamp(-1.0, 1.0) - action).detach()
        return action, dist.entropy().sum(-1) if with_entropy else None

    def mode(self, feat: Tensor) -> Tensor:
        """The most likely action (argmax one-hot, or the mean)."""
        raw = self.net(feat)
        if self.discrete:
            return mode_onehot(raw.float())
        return bounded_normal(raw).mean

    def log_prob_entropy(self, feat: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """log pi(action | feat) and the entropy, for REINFORCE."""
        raw = self.net(feat)
        if self.discrete:
            log_probs = unimix_logits(raw, self.unimix)
            return (action * log_probs).sum(-1), categorical_entropy(log_probs)
        dist = bounded_normal(raw)
        return dist.log_prob(action).sum(-1), dist.entropy().sum(-1)


class ActorCritic(nn.Module):
    """One actor trained on the weighted sum of normalised advantages of one critic per source.

    Each critic is a twohot symlog value head regressed on lambda-returns that bootstrap from
    the critic, plus a regulariser towards its slow (EMA) copy's predictions (DreamerV3).
    """

    def __init__(self, feat_dim: int, action_dim: int, discrete: bool, sources: tuple[str, ...], cfg: AgentConfig):
        super().__init__()
        if not sources:
            raise ValueError("an ActorCritic needs at least one reward source")
        self.cfg, self.sources = cfg, tuple(sources)
        self.backprop = not discrete and cfg.actor_grad_cont == "backprop"
        self.actor = Actor(feat_dim, action_dim, discrete, cfg)
        self.critics = nn.ModuleDict({name: MLP(feat_dim, cfg.units, cfg.layers, cfg.bins, zero_out=True)
                                      for name in sources})
        self.slow_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.normalizers = nn.ModuleDict({name: ReturnNormalizer(cfg.retnorm_low, cfg.retnorm_high,
                                                                 cfg.retnorm_decay) for name in sources})
        self.twohot = TwoHot(cfg.bins)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    def optimizers(self) -> dict[str, Optimizer]:
        """New optimisers of the actor and the critics (DreamerV3's actor/critic settings), for their owner."""
        cfg = self.cfg
        return {"actor": Optimizer(self.actor.parameters(), cfg.actor_lr, cfg.ac_eps, cfg.ac_grad_clip),
                "critic": Optimizer(self.critics.parameters(), cfg.critic_lr, cfg.ac_eps, cfg.ac_grad_clip)}

    def returns(self, traj: dict[str, Tensor], rewards: dict[str, Tensor]) -> dict[str, tuple[Tensor, Tensor]]:
        """Per source: (lambda-return (H, N), critic value (H+1, N)).

        The returns bootstrap from the critic itself, as DreamerV3 does; the slow copy is only the
        target of the critic's regulariser. Differentiable through ``traj`` for a dynamics-backprop
        actor; detached otherwise.
        """
        out = {}
        with torch.set_grad_enabled(self.backprop and torch.is_grad_enabled()):
            for name in self.sources:
                value = self.twohot.decode(self.critics[name](traj["feat"]))  # (H+1, N)
                ret = lambda_return(rewards[name].float(), traj["cont"], value, self.cfg.discount, self.cfg.lambda_)
                out[name] = (ret, value)
        return out

    def advantages(self, returns: dict[str, tuple[Tensor, Tensor]]) -> dict[str, Tensor]:
        """Update each source's return normaliser, then (R - v) / max(1, S) per source."""
        advs = {}
        for name, (ret, value) in returns.items():
            self.normalizers[name].update(ret)
            advs[name] = (ret - value[:-1]) / self.normalizers[name].scale()
        return advs

    def actor_loss(self, traj: dict[str, Tensor], adv: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
        """The actor's loss on an imagined trajectory and its entropy (H, N): dynamics backprop of the
        combined advantage (continuous, ``actor_grad_cont: backprop``) or REINFORCE with its detached value."""
        entropy_weight = self.cfg.entropy
        if self.backprop:
            return -(weight * (adv + entropy_weight * traj["entropy"])).mean(), traj["entropy"].detach()
        log_prob, entropy = self.actor.log_prob_entropy(traj["feat"][:-1].detach(), traj["action"].detach())
        return -(weight * (log_prob * adv.detach() + entropy_weight * entropy)).mean(), entropy

    def critic_loss(self, feat: Tensor, rets: dict[str, Tensor], weight: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """Summed over sources: each critic's twohot NLL of its lambda-return plus of its slow copy's
        value, weighted by the trajectory's discount weight; also each source's term."""
        losses = {}
        for name, ret in rets.items():
            log_probs = torch.log_softmax(self.critics[name](feat).float(), -1)  # (H, N, bins)
            with torch.no_grad():
                slow_value = self.twohot.decode(self.slow_critics[name](feat))  # (H, N)
            loss = self.twohot.nll(log_probs, ret) + self.twohot.nll(log_probs, slow_value)
            losses[name] = (weight * loss).mean()
        return sum(losses.values()), losses  # type: ignore[return-value]

    def update(self, traj: dict[str, Tensor], returns: dict[str, tuple[Tensor, Tensor]],
               weights: dict[str, float | Tensor], actor_opt: Optimizer, critic_opt: Optimizer,
               actor_loss_fn: Callable[..., tuple[Tensor, Tensor]] | None = None,
               critic_loss_fn: Callable[..., tuple[Tensor, dict[str, Tensor]]] | None = None) -> dict[str, Tensor]:
        """One actor step and one critic step with the owner's optimisers; returns metrics as 0-d tensors.
        ``actor_loss_fn`` / ``critic_loss_fn``: :meth:`actor_loss` / :meth:`critic_loss` as the owner calls
        them (compiled or not, :class:`sensei.agent.compiled.StepFunctions`; None: the methods)."""
        advs = self.advantages(returns)
        adv = combine_advantages(advs, weights)  # (H, N)
        weight = traj["weight"].detach()
        actor_loss, entropy = (actor_loss_fn or self.actor_loss)(traj, adv, weight)
        metrics: dict[str, Tensor] = {"actor_loss": actor_loss.detach(), "entropy": entropy.detach().mean()}
        metrics.update(advantage_balance(advs, weights))
        metrics["actor_grad_norm"] = actor_opt.step(actor_loss)

        rets = {name: ret.detach() for name, (ret, _value) in returns.items()}
        critic_loss, losses = (critic_loss_fn or self.critic_loss)(traj["feat"][:-1].detach(), rets, weight)
        for name, ret in rets.items():
            metrics[f"critic_loss/{name}"] = losses[name].detach()
            metrics[f"return/{name}"] = ret.mean()
            metrics[f"return_scale/{name}"] = self.normalizers[name].scale()
        metrics["critic_grad_norm"] = critic_opt.step(critic_loss)
        self.updates += 1
        if int(self.updates) % self.cfg.slow_critic_every == 0:
            lerp_params_(self.slow_critics, self.critics, self.cfg.slow_critic_fraction)
        return metrics
