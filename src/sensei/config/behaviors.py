"""Behaviours as data: what the acting policy maximises, one entry of :data:`BEHAVIOR_TABLE` each.

A behaviour is a dict of reward scales, as in danijar's dreamerv3: source -> weight, where a
source is a reward the world model can score on an imagined trajectory
(:data:`sensei.agent.behaviors.REWARD_FNS`: ``reward`` the task reward r, ``r_sem`` the
semantic-reward head, ``r_dis`` the ensemble disagreement) and a weight is a constant or the name
of a :class:`~sensei.config.BehaviorConfig` field (``chi``, ``beta``, ``alpha_explore``, ...). A
behaviour with ``go`` weights switches between its ``explore`` and ``go`` weights per imagined step
(SENSEI's Go-Explore switch, :func:`sensei.agent.behaviors.switch_weights`). Sources whose weight
is 0 everywhere are left out (``chi = 0``: task-free exploration), and a behaviour left with no
source acts uniformly at random.

Adding a behaviour is one entry; everything else (the world model's heads, whether there is an
ensemble, the critics, whether an R_psi is needed, the CLI's choices) is read from the table.
The table is torch-free, so the config checks ``behavior.name`` against it without the agent.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from sensei.config.schema import BehaviorConfig
from sensei.errors import ConfigError, did_you_mean

Weight = float | str  # a constant, or the name of a BehaviorConfig field


@dataclass(frozen=True)
class BehaviorSpec:
    """One behaviour: its reward sources with their weights, and the switch's go weights if it has one."""

    explore: Mapping[str, Weight]  # source -> weight (the only weights of a behaviour without a switch)
    go: Mapping[str, Weight] | None = None  # the go weights of the Go-Explore switch; None: no switch
    doc: str = ""
    model_free: bool = False  # trained by sensei.baselines (Stable-Baselines3), not the DreamerV3 agent

    @property
    def sources(self) -> tuple[str, ...]:
        """Every source the behaviour can use (before dropping zero weights)."""
        return tuple(self.explore)

    @property
    def needs_motif(self) -> bool:
        """Needs a distilled R_psi (``motif.checkpoint``): the replay stores r_sem, the world model predicts it."""
        return "r_sem" in self.explore

    @property
    def needs_ensemble(self) -> bool:
        """Uses the Plan2Explore ensemble's disagreement r_dis."""
        return "r_dis" in self.explore

    @property
    def switch(self) -> bool:
        """Switches between go and explore weights (SENSEI)."""
        return self.go is not None


_TASK_FREE: dict[str, Weight] = {"reward": "chi"}  # the task reward enters every exploration behaviour as chi * r
BEHAVIOR_TABLE: dict[str, BehaviorSpec] = {
    "random": BehaviorSpec({}, doc="uniform random actions, no actor"),
    "dreamer": BehaviorSpec({"reward": 1.0}, doc="DreamerV3 on the task reward"),
    "p2e": BehaviorSpec({**_TASK_FREE, "r_dis": "beta"}, doc="Plan2Explore: chi r + beta r_dis"),
    "motif": BehaviorSpec({**_TASK_FREE, "r_sem": "alpha_explore"},
                          doc="pure Motif, SENSEI with beta = 0: chi r + alpha_explore r_sem"),
    "fixed": BehaviorSpec({**_TASK_FREE, "r_sem": "alpha_explore", "r_dis": "beta_explore"},
                          doc="fixed weights, no switch: chi r + alpha_explore r_sem + beta_explore r_dis"),
    "sensei": BehaviorSpec({**_TASK_FREE, "r_sem": "alpha_explore", "r_dis": "beta_explore"},
                           go={**_TASK_FREE, "r_sem": "alpha_go", "r_dis": "beta_go"},
                           doc="SENSEI, the paper's eq. r_expl (full form) with the Go-Explore switch"),
    "ppo": BehaviorSpec({"reward": 1.0}, model_free=True, doc="PPO (Stable-Baselines3) on the task reward"),
    "rnd": BehaviorSpec({"reward": "chi"}, model_free=True,
                        doc="RND on PPO: baseline.rnd_ext_coef r + baseline.rnd_int_coef r_int (sensei.baselines)"),
}
BEHAVIORS = tuple(BEHAVIOR_TABLE)
SEMANTIC_BEHAVIORS = tuple(name for name, spec in BEHAVIOR_TABLE.items() if spec.needs_motif)  # need an R_psi


def behavior_spec(name: str) -> BehaviorSpec:
    """The table entry of ``name``; an unknown name is a :class:`ConfigError` naming the closest one."""
    if name not in BEHAVIOR_TABLE:
        raise ConfigError(f"behavior.name: {name!r} is not one of {', '.join(BEHAVIORS)}"
                          f"{did_you_mean(name, BEHAVIORS)}")
    return BEHAVIOR_TABLE[name]


def _resolve(weights: Mapping[str, Weight], cfg: BehaviorConfig) -> dict[str, float]:
    return {name: float(getattr(cfg, w) if isinstance(w, str) else w) for name, w in weights.items()}


def reward_sources(cfg: BehaviorConfig) -> tuple[str, ...]:
    """The sources (one critic each) of the exploration policy: the table's, less those weighted 0 everywhere."""
    spec = behavior_spec(cfg.name)
    explore = _resolve(spec.explore, cfg)
    go = _resolve(spec.go, cfg) if spec.go is not None else {}
    return tuple(name for name in spec.sources if explore[name] != 0.0 or go.get(name, 0.0) != 0.0)


def source_weights(cfg: BehaviorConfig, mode: str = "explore") -> dict[str, float]:
    """{source: weight} of :func:`reward_sources` in ``mode`` (``explore``, or ``go`` for a switch)."""
    spec = behavior_spec(cfg.name)
    table = spec.go if mode == "go" and spec.go is not None else spec.explore
    weights = _resolve(table, cfg)
    return {name: weights[name] for name in reward_sources(cfg)}


def reward_head_gradient(cfg: BehaviorConfig) -> bool:
    """Whether the task-reward head shapes the representation: only when the policy maximises r."""
    return "reward" in reward_sources(cfg)
