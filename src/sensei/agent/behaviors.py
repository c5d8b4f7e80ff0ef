"""The behaviours' reward machinery: the reward sources scored on imagined trajectories and SENSEI's switch.

What each behaviour maximises is data, :data:`sensei.config.behaviors.BEHAVIOR_TABLE` (torch-free, so
the config reads it): source -> weight, where a source is a
reward of :data:`REWARD_FNS` (``reward`` the task reward r, ``r_sem`` the semantic-reward head,
``r_dis`` the ensemble disagreement) and a weight a constant or a :class:`~sensei.config.BehaviorConfig`
field. A behaviour with ``go`` weights switches between its ``explore`` and ``go`` weights per imagined
step (SENSEI's Go-Explore switch, :func:`switch_weights`).

Value normalisation: each source has its own critic and return normaliser, computed on the
unweighted returns, and the actor's advantage is sum_source w_source * normalised advantage.
With ``normalize_weights`` every weight is divided by the sum of the explore weights, fixed per
behaviour (the authors' code; the paper: "to compute this normalization for the exploration
policy we use alpha_explore and beta_explore of the high percentile region"), so explore and go
see the same normalised advantages re-weighted.

Where the paper's text and the authors' code differ, :data:`sensei.config.variants.VARIANTS` holds both
(and the offset-free default) and ``behavior.variant`` picks one
(:func:`sensei.config.variants.resolve_variant`); README "Exploration reward" lists them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn

from sensei.agent.actor_critic import ReturnNormalizer
from sensei.agent.nets import LatentFeat
from sensei.config import BehaviorConfig
from sensei.config.behaviors import behavior_spec, reward_sources, source_weights
from sensei.errors import ConfigError

if TYPE_CHECKING:
    from sensei.agent.ensemble import Ensemble
    from sensei.agent.world_model import WorldModel


# -- reward sources -------------------------------------------------------------------------------
RewardFn = Callable[["WorldModel", "Ensemble | None", dict], Tensor]


def head_reward(name: str) -> RewardFn:
    """The source read from the world model's scalar head ``name`` at s_{t+1}: (H, N)."""

    def reward(world_model: WorldModel, ensemble: Ensemble | None, traj: dict) -> Tensor:
        return world_model.predict(name, traj["feat"][1:])

    reward.__doc__ = f"Head {name!r} at s_1..s_H of an imagined trajectory."
    return reward


def disagreement_reward(world_model: WorldModel, ensemble: Ensemble | None, traj: dict) -> Tensor:
    """r_dis of (h_t, z_t, a_t) for t = 0..H-1: (H, N).

    Computed without gradient except for a dynamics-backprop actor, where it reaches the action
    through h_t and a_t.
    """
    feat, action = traj["feat"][:-1], traj["action"]
    if isinstance(feat, LatentFeat):  # z_t already as class indices
        deter, stoch_index = feat.deter, feat.index  # (H, N, deter), (H, N, S)
    else:
        deter = feat[..., :world_model.cfg.deter]
        stoch_index = ensemble.stoch_index(feat[..., world_model.cfg.deter:])
    with torch.set_grad_enabled(torch.is_grad_enabled() and action.requires_grad):
        dense = torch.cat([deter, action.to(deter.dtype)], -1).flatten(0, 1)
        r_dis = ensemble.disagreement(dense, stoch_index.flatten(0, 1))
    return r_dis.view(action.shape[:2])


REWARD_FNS: dict[str, RewardFn] = {
    "reward": head_reward("reward"),
    "r_sem": head_reward("r_sem"),
    "r_dis": disagreement_reward,
}


def imagined_rewards(sources: tuple[str, ...], world_model: WorldModel, ensemble: Ensemble | None,
                     traj: dict) -> dict[str, Tensor]:
    """{source: (H, N)} rewards of the imagined transitions s_t -> s_{t+1} (trajectory layout of actor_critic)."""
    return {name: REWARD_FNS[name](world_model, ensemble, traj) for name in sources}


# -- the Go-Explore switch ------------------------------------------------------------------------
def switch_weights(explore: Tensor, explore_weights: dict[str, float], go_weights: dict[str, float]
                   ) -> dict[str, Tensor | float]:
    """Per-step weights of the paper's eq. r_expl (full form, Suppl. "Reward weighting").

    r_expl = chi r + (alpha_explore r_sem + beta_explore r_dis  where ``explore``
                      else  alpha_go r_sem + beta_go r_dis);
    ``explore`` (H, N) bool. A source weighted alike in both states keeps a scalar weight.
    """
    weights: dict[str, Tensor | float] = {}
    for name, w_explore in explore_weights.items():
        w_go = go_weights[name]
        weights[name] = w_explore if w_explore == w_go else torch.where(explore, w_explore, w_go).float()
    return weights


class QuantileEMA(nn.Module):
    """Q_k as an EMA of the batch k-th quantile (paper Suppl. "Quantile estimation").

    ``threshold: quantile`` (the paper): the EMA runs on the quantile itself,
    ``value <- decay * value + (1 - decay) * q``, seeded by the first batch.

    ``threshold: standardized`` (offset_free): the same EMA, but of the quantile's place in the
    batch, ``z = (q - mean) / std``, and the threshold is ``mean + std * EMA(z)`` of the current
    batch. Why: while the r_sem head learns, its level drifts by far more per hundred updates
    than it spreads across states (measured on DoorKey-8x8, 421 updates: mean -0.01 -> -0.35,
    std across imagined states 2e-5 to 3e-4), so an EMA of the raw quantile lags outside the
    batch's range and the switch is all-or-nothing, although the head already ranks states
    (correlation 0.26 with its targets). In the standardised frame a level or scale drift cannot
    outrun the estimate, about 1-k of the steps are explored in every batch, and the EMA still
    smooths the quantile's batch-to-batch noise. A batch with no spread at all (the zero-initialised
    head) is all "explore" and leaves the estimate alone.
    """

    def __init__(self, k: float, decay: float, standardized: bool = False):
        super().__init__()
        self.k, self.decay, self.standardized = k, decay, standardized
        self.register_buffer("value", torch.zeros(()))  # the quantile, or its z-score when standardized
        self.register_buffer("initialised", torch.zeros((), dtype=torch.bool))

    def _fold(self, q: Tensor) -> None:
        self.value.copy_(torch.where(self.initialised, self.decay * self.value + (1.0 - self.decay) * q, q))
        self.initialised.fill_(True)

    @torch.no_grad()
    def update(self, s: Tensor) -> Tensor:
        """Fold in this batch's k-th quantile of ``s`` and return the threshold for ``s``."""
        s = s.detach().flatten().float()
        q = torch.quantile(s, self.k)
        if not self.standardized:
            self._fold(q)
            return self.value.clone()
        mean, std = s.mean(), s.std()
        if not bool(std > 1e-6 * (mean.abs() + 1e-6)):  # no spread to place the quantile in
            return s.min()
        self._fold((q - mean) / std)
        return mean + std * self.value

    def current(self) -> Tensor:
        """The estimate as stored (a z-score when standardized), for logging without a batch."""
        return self.value.clone()


class PercentileScale(nn.Module):
    """The authors' threshold (``threshold: scale``): max(1, EMA P_k - EMA P_5) of the switch signal.

    The scale output of a DreamerV3 percentile normaliser run on s_t with high = k, both EMAs
    starting at 0: s_t must exceed this spread to count as "explore".
    """

    def __init__(self, k: float, decay: float):
        super().__init__()
        self.percentiles = ReturnNormalizer(5.0, 100.0 * k, decay)

    @torch.no_grad()
    def update(self, s: Tensor) -> Tensor:
        """Fold in this batch's percentiles of ``s`` and return the threshold."""
        self.percentiles.update(s)
        return self.percentiles.scale()


class ExplorationReward(nn.Module):
    """The source weights of the exploration policy for the configured behaviour (and the switch's state).

    ``cfg`` must be resolved (:func:`resolve_variant`) when the behaviour has a switch.

    The early phase (``behavior.min_spread`` > 0, quantile thresholds; off by default): until the
    r_sem head's std across the batch's imagined states reaches ``min_spread`` x
    :attr:`reference_spread` (R_psi's std on its training data, in the units the replay stores; set
    by the trainer), every step is in "explore" (Plan2Explore-like: nothing is known to be
    interesting yet), logged as ``sensei/early_explore``; the quantile EMA is seeded by the first
    batch after it. Off by default because the standardised threshold (offset_free) uses the head's
    ranking from the first update, and that ranking is informative long before its spread is large
    (see :class:`QuantileEMA`). The head's spread is logged as ``sensei/r_sem_spread`` whenever r_sem
    is a source, and its fit to R_psi on the replay as ``wm/r_sem_fit``, so a reader sees when the
    head has learnt.
    """

    def __init__(self, cfg: BehaviorConfig):
        super().__init__()
        self.cfg = cfg
        self.spec = behavior_spec(cfg.name)
        self.sources = reward_sources(cfg)
        explore = source_weights(cfg, "explore")
        total = sum(explore.values())
        if cfg.normalize_weights and explore and total <= 0.0:
            raise ConfigError(f"the explore weights of {cfg.name!r} sum to {total}; make them positive or set "
                              "behavior.normalize_weights=false")
        norm = total if cfg.normalize_weights and explore else 1.0
        self.explore_weights = {name: w / norm for name, w in explore.items()}
        self.go_weights = {name: w / norm for name, w in source_weights(cfg, "go").items()}
        self.threshold: QuantileEMA | PercentileScale | None = None
        self.reference_spread: float | None = None  # R_psi's std on D_init (stored units); None: unknown
        if self.spec.switch:
            if cfg.threshold is None or cfg.switch_on is None:
                raise ConfigError("behavior.threshold / behavior.switch_on are unset; build the config with "
                                  "load_config or sensei.agent.behaviors.resolve_variant")
            if cfg.threshold == "scale":
                self.threshold = PercentileScale(cfg.quantile, cfg.quantile_ema)
            else:
                self.threshold = QuantileEMA(cfg.quantile, cfg.quantile_ema, cfg.threshold == "standardized")

    def weights(self, rewards: dict[str, Tensor], returns: dict[str, tuple[Tensor, Tensor]]
                ) -> tuple[dict[str, Tensor | float], dict[str, Tensor]]:
        """{source: weight} for imagined rewards (H, N) and per-source (return, value); plus metrics.

        For SENSEI the switch signal of step t is the predicted r_sem of the transition
        s_t -> s_{t+1} (``switch_on: reward``, the paper's text) or the lambda-return R_t of the
        r_sem critic (``switch_on: return``, the authors' code). The first thresholds how
        interesting the next state is, the second how interesting the future reachable from s_t
        is, which is smoother and switches to "explore" already on the way to an interesting state.
        """
        metrics: dict[str, Tensor] = {}
        spread = None
        if "r_sem" in rewards:
            spread = rewards["r_sem"].detach().float().std()
            metrics["sensei/r_sem_spread"] = spread
            if self.reference_spread:
                metrics["sensei/r_sem_spread_ratio"] = spread / self.reference_spread
        if self.threshold is None:
            return dict(self.explore_weights), metrics
        s = rewards["r_sem"] if self.cfg.switch_on == "reward" else returns["r_sem"][0]
        # The early phase applies to the quantile thresholds, when R_psi's spread is known.
        phased = isinstance(self.threshold, QuantileEMA) and self.cfg.min_spread > 0 and bool(self.reference_spread)
        early = phased and bool(spread < self.cfg.min_spread * self.reference_spread)
        if early:  # all "explore"; the quantile EMA is seeded by the first batch after the early phase
            threshold = s.detach().float().min() if self.threshold.standardized else self.threshold.current()
            explore = torch.ones_like(s, dtype=torch.bool)
        else:
            threshold = self.threshold.update(s)
            explore = s.detach() >= threshold
        if phased:
            metrics["sensei/early_explore"] = torch.tensor(float(early))
        weights = switch_weights(explore, self.explore_weights, self.go_weights)
        metrics.update({"sensei/threshold": threshold.clone(), "sensei/explore_fraction": explore.float().mean()})
        if self.cfg.threshold == "standardized":
            metrics["sensei/threshold_z"] = self.threshold.current()
        return weights, metrics


class SwitchWatch:
    """Warns when SENSEI's go/explore share sits where it should not for ``patience`` log records in a row.

    Two conditions, each warned once, with its likely cause:

    - **stuck**: every imagined step in one mode (share 0 or 1);
    - **off target**: the share outside [0.5 (1-k), min(1, 2 (1-k) + 0.2)], far from the 1-k that a
      quantile threshold aims at.

    Under ``behavior.threshold: scale`` (the authors' code) the switch compares the raw lambda-return
    of the r_sem critic with max(1, P_k - P_5) of that same return, a spread. R_psi is learnt from
    preferences only, so its offset is arbitrary, and with horizon 333 the offset dominates the
    return: a negative offset keeps the agent in "go" mode, a large positive one in "explore" mode.
    A public run of the authors' code on Robodesk had R_psi near +3 per step and sat in "explore"
    on most imagined steps; our oracle-trained MiniGrid R_psi came out negative and never left "go".
    Under ``quantile`` the causes are the early phase (the r_sem head not yet spread out, see
    :class:`ExplorationReward`) or the EMA of the quantile lagging predictions that drift.
    """

    PREFIX = "train/expl/sensei/"

    def __init__(self, threshold_kind: str | None, patience: int = 3, quantile: float = 0.9):
        self.threshold_kind, self.patience, self.k = threshold_kind, patience, quantile
        self.low, self.high = 0.5 * (1.0 - quantile), min(1.0, 2.0 * (1.0 - quantile) + 0.2)
        self.mode: str | None = None
        self.count = 0
        self.off_count = 0
        self.warned = False  # the stuck warning was given
        self.warned_off = False  # the off-target warning was given

    def check(self, record: Mapping[str, Any]) -> str | None:
        """Fold in one metrics record; a warning text the first time a condition holds ``patience`` times."""
        fraction = record.get(self.PREFIX + "explore_fraction")
        if fraction is None:
            return None
        fraction = float(fraction)
        mode = "go" if fraction <= 0.0 else "explore" if fraction >= 1.0 else None
        self.count = self.count + 1 if mode is not None and mode == self.mode else int(mode is not None)
        self.mode = mode
        off = not self.low <= fraction <= self.high
        self.off_count = self.off_count + 1 if off else 0
        if not self.warned and self.count >= self.patience:
            self.warned = self.warned_off = True  # the stuck warning says all the off-target one would
            return self._stuck_text(record, mode)
        if not self.warned_off and self.off_count >= self.patience:
            self.warned_off = True
            return (f"SENSEI's switch sent {fraction:.0%} of imagined steps to 'explore' for {self.off_count} log "
                    f"intervals, far from the 1-k = {1.0 - self.k:.0%} it aims at (outside "
                    f"[{self.low:.0%}, {self.high:.0%}]); {self._cause(record)}")
        return None

    def _stuck_text(self, record: Mapping[str, Any], mode: str | None) -> str:
        ret, threshold = record.get("train/expl/return/r_sem"), record.get(self.PREFIX + "threshold")
        return (f"SENSEI's switch has stayed in {mode!r} mode on every imagined step for {self.count} log "
                f"intervals (mean r_sem return {_fmt(ret)}, threshold {_fmt(threshold)}), so only the "
                f"{mode} weights act; {self._cause(record)}")

    def _cause(self, record: Mapping[str, Any]) -> str:
        if self.threshold_kind == "scale":
            return ("behavior.threshold=scale (the authors' code) compares the raw r_sem return with "
                    "max(1, P_k - P_5) of itself, so R_psi's arbitrary offset picks the mode: "
                    "--set behavior.threshold=quantile uses the paper's Q_k, which sends a 1-k share of the "
                    "imagined steps to 'explore' whatever the offset")
        early = record.get(self.PREFIX + "early_explore")
        if early is not None and float(early) >= 0.5:
            spread = _fmt(record.get(self.PREFIX + "r_sem_spread"))
            return (f"the r_sem head's spread across imagined states ({spread}, "
                    f"{_fmt(record.get(self.PREFIX + 'r_sem_spread_ratio'))} of R_psi's on D_init) is below "
                    "behavior.min_spread, so SENSEI explores by disagreement until the head has learnt to tell "
                    "states apart (the early phase; --set behavior.min_spread=0 switches anyway)")
        return ("the r_sem head's predictions drift faster than the EMA of their k-quantile follows "
                "(behavior.quantile_ema); the share returns to 1-k once the head settles")


def _fmt(value: Any) -> str:
    return "n/a" if value is None else f"{float(value):.3g}"
