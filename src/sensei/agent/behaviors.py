"""What the exploration policy maximises: reward sources and their weights per behaviour.

Every behaviour is a set of reward sources (``reward`` the task reward r, ``r_sem`` the
world model's semantic-reward head, ``r_dis`` the ensemble disagreement), each with its own
critic and return normaliser, and a weight per source (a scalar, or per imagined step for
SENSEI's Go-Explore switch). Config fields used (``cfg.behavior``):

* ``random``: no actor; uniform random actions.
* ``dreamer``: reward (weight 1).
* ``p2e``: chi * r + beta * r_dis (``chi``, ``beta``).
* ``motif``: chi * r + alpha_explore * r_sem (``chi``, ``alpha_explore``): SENSEI with beta = 0.
* ``fixed``: chi * r + alpha_explore * r_sem + beta_explore * r_dis, no switch.
* ``sensei``: the paper's eq. r_expl (full form), see :func:`sensei_switch`.

The ``reward`` source is present only when chi > 0 (or for dreamer).

Value normalisation: each source's returns are normalised by its own percentile scale,
computed on the unweighted returns, and the weights multiply the normalised advantages.
For SENSEI the paper says the normalisation of the exploration policy uses alpha_explore and
beta_explore "of the high percentile region"; we read this as: the per-source scales do not
depend on the go/explore state, so in the explore region the actor sees exactly the
DreamerV3 multi-critic objective with critic scales (chi, alpha_explore, beta_explore), and
in the go region the same normalised advantages re-weighted by (chi, alpha_go, beta_go).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sensei.config import BehaviorConfig

TASK_FREE_BEHAVIORS = ("random", "p2e", "sensei", "motif", "fixed")
SEMANTIC_BEHAVIORS = ("sensei", "motif", "fixed")


def reward_sources(cfg: BehaviorConfig) -> tuple[str, ...]:
    """The reward sources (one critic each) of the exploration policy of ``cfg.name``."""
    if cfg.name == "random":
        return ()
    if cfg.name == "dreamer":
        return ("reward",)
    sources = ("reward",) if cfg.chi > 0 else ()
    if cfg.name in SEMANTIC_BEHAVIORS:
        sources += ("r_sem",)
    if cfg.name in ("p2e", "sensei", "fixed"):
        sources += ("r_dis",)
    return sources


def uses_semantic_reward(cfg: BehaviorConfig) -> bool:
    """Whether the world model needs an ``r_sem`` head (and the replay an ``r_sem`` key)."""
    return cfg.name in SEMANTIC_BEHAVIORS


def uses_disagreement(cfg: BehaviorConfig) -> bool:
    """Whether the behaviour needs the Plan2Explore ensemble."""
    return "r_dis" in reward_sources(cfg)


def reward_head_gradient(cfg: BehaviorConfig) -> bool:
    """Whether the task-reward head shapes the representation: not during task-free exploration (chi == 0)."""
    return cfg.name == "dreamer" or cfg.chi > 0


def static_weights(cfg: BehaviorConfig) -> dict[str, float]:
    """Scalar weights of the sources for every behaviour without a switch."""
    if cfg.name == "dreamer":
        return {"reward": 1.0}
    weights = {"reward": cfg.chi, "r_sem": cfg.alpha_explore}
    weights["r_dis"] = cfg.beta if cfg.name == "p2e" else cfg.beta_explore
    return {name: weights[name] for name in reward_sources(cfg)}


def sensei_switch(s: Tensor, threshold: Tensor | float, cfg: BehaviorConfig) -> dict[str, Tensor | float]:
    """Per-step weights of the paper's eq. r_expl (full form, Suppl. "Reward weighting").

    r_expl = chi r + (alpha_explore r_sem + beta_explore r_dis  if s >= Q_k  else  alpha_go r_sem + beta_go r_dis),
    with ``s`` (H, N) the switch signal and ``threshold`` Q_k. Returns {source: weight}.
    """
    explore = s >= threshold
    weights: dict[str, Tensor | float] = {
        "r_sem": torch.where(explore, cfg.alpha_explore, cfg.alpha_go).to(s.dtype),
        "r_dis": torch.where(explore, cfg.beta_explore, cfg.beta_go).to(s.dtype),
    }
    if cfg.chi > 0:
        weights["reward"] = cfg.chi
    return weights


class QuantileEMA(nn.Module):
    """Q_k as an EMA of the k-th quantile of each batch (paper Suppl. "Quantile estimation").

    The first batch sets the estimate; later ones fold in with ``value <- decay * value + (1 - decay) * q``.
    """

    def __init__(self, k: float, decay: float):
        super().__init__()
        self.k, self.decay = k, decay
        self.register_buffer("value", torch.zeros(()))
        self.register_buffer("initialised", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def update(self, s: Tensor) -> Tensor:
        """Fold in the k-th quantile of ``s`` and return the new estimate."""
        q = torch.quantile(s.detach().flatten().float(), self.k)
        self.value.copy_(torch.where(self.initialised, self.decay * self.value + (1.0 - self.decay) * q, q))
        self.initialised.fill_(True)
        return self.value


class ExplorationReward(nn.Module):
    """The source weights of the exploration policy for the configured behaviour."""

    def __init__(self, cfg: BehaviorConfig):
        super().__init__()
        self.cfg = cfg
        self.sources = reward_sources(cfg)
        self.quantile = QuantileEMA(cfg.quantile, cfg.quantile_ema) if cfg.name == "sensei" else None

    def weights(self, rewards: dict[str, Tensor], returns: dict[str, tuple[Tensor, Tensor]]
                ) -> tuple[dict[str, Tensor | float], dict[str, Tensor]]:
        """{source: weight} for imagined rewards (H, N) and per-source (return, value); plus metrics.

        For SENSEI the switch signal of step t is the predicted r_sem of the transition
        s_t -> s_{t+1} (``switch_on: reward``, the paper's text) or the lambda-return R_t of the
        r_sem critic (``switch_on: return``, the authors' code). The first thresholds how
        interesting the next state is, the second how interesting the future reachable from s_t
        is, which is smoother and switches to "explore" already on the way to an interesting state.
        """
        if self.quantile is None:
            return static_weights(self.cfg), {}
        s = rewards["r_sem"] if self.cfg.switch_on == "reward" else returns["r_sem"][0]
        threshold = self.quantile.update(s)
        weights = sensei_switch(s.detach(), threshold, self.cfg)
        explore_fraction = (s >= threshold).float().mean()
        return weights, {"sensei/quantile": threshold.clone(), "sensei/explore_fraction": explore_fraction}
