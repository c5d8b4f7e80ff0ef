"""Reward sources per behaviour and SENSEI's Go-Explore switch (paper eq. r_expl, full form)."""

import pytest
import torch

from sensei.agent.behaviors import ExplorationReward, PercentileScale, QuantileEMA, switch_weights
from sensei.config import BehaviorConfig, load_config
from sensei.config.behaviors import (
    BEHAVIOR_TABLE,
    BehaviorSpec,
    behavior_spec,
    reward_head_gradient,
    reward_sources,
    source_weights,
)
from sensei.errors import ConfigError


def test_quantile_ema_first_batch_initialises_then_averages():
    q = QuantileEMA(k=0.9, decay=0.99)
    first = torch.arange(11.0)  # 0.9 quantile = 9
    assert torch.isclose(q.update(first), torch.tensor(9.0))
    second = torch.arange(11.0) + 100.0  # 0.9 quantile = 109
    assert torch.isclose(q.update(second), torch.tensor(0.99 * 9.0 + 0.01 * 109.0))


def test_switch_picks_explore_weights_at_or_above_threshold():
    cfg = BehaviorConfig(name="sensei", chi=0.0, alpha_explore=0.3, beta_explore=1.0, alpha_go=1.0, beta_go=0.1)
    s = torch.tensor([[0.1, 0.5], [0.9, 0.2]])
    explore = torch.tensor([[False, True], [True, False]])
    weights = switch_weights(s >= 0.5, source_weights(cfg, "explore"), source_weights(cfg, "go"))
    assert torch.equal(weights["r_sem"], torch.where(explore, 0.3, 1.0))
    assert torch.equal(weights["r_dis"], torch.where(explore, 1.0, 0.1))
    assert "reward" not in weights  # chi == 0: task-free
    task_cfg = BehaviorConfig(name="sensei", chi=1.0)
    with_task = switch_weights(s >= 0.5, source_weights(task_cfg, "explore"), source_weights(task_cfg, "go"))
    assert with_task["reward"] == 1.0


def _imagined(H=6, N=7):
    torch.manual_seed(0)
    rewards = {"r_sem": torch.randn(H, N), "r_dis": torch.rand(H, N)}
    returns = {"r_sem": (torch.randn(H, N), torch.zeros(H + 1, N)), "r_dis": (torch.rand(H, N), torch.zeros(H + 1, N))}
    return rewards, returns


def _paper(**kw):
    """The paper's threshold (EMA of the batch quantile) with unnormalised weights, to read the switch alone."""
    return BehaviorConfig(name="sensei", threshold="quantile", normalize_weights=False, **kw)


def test_switch_on_reward_uses_predicted_r_sem_and_on_return_uses_critic_return():
    rewards, returns = _imagined()
    for switch_on, signal in (("reward", rewards["r_sem"]), ("return", returns["r_sem"][0])):
        cfg = _paper(switch_on=switch_on, quantile=0.75)
        weights, metrics = ExplorationReward(cfg).weights(rewards, returns)
        threshold = torch.quantile(signal, 0.75)  # first batch: the EMA is this batch's quantile
        assert torch.isclose(metrics["sensei/threshold"], threshold)
        explore = signal >= threshold
        assert torch.equal(weights["r_sem"], torch.where(explore, cfg.alpha_explore, cfg.alpha_go))
        assert torch.equal(weights["r_dis"], torch.where(explore, cfg.beta_explore, cfg.beta_go))
    assert not torch.equal(rewards["r_sem"] >= torch.quantile(rewards["r_sem"], 0.75),
                           returns["r_sem"][0] >= torch.quantile(returns["r_sem"][0], 0.75))


def test_quantile_estimate_persists_across_batches():
    rewards, returns = _imagined()
    explorer = ExplorationReward(_paper(switch_on="reward", quantile=0.5, quantile_ema=0.9))
    explorer.weights(rewards, returns)
    shifted = {"r_sem": rewards["r_sem"] + 10.0, "r_dis": rewards["r_dis"]}
    _, metrics = explorer.weights(shifted, returns)
    expected = 0.9 * torch.quantile(rewards["r_sem"], 0.5) + 0.1 * torch.quantile(shifted["r_sem"], 0.5)
    assert torch.isclose(metrics["sensei/threshold"], expected)
    assert metrics["sensei/explore_fraction"] == 1.0  # every shifted step clears the slow threshold


def test_authors_threshold_is_the_percentile_scale_of_the_signal():
    # s = 0, 1, ..., 100: P5 = 5, P90 = 90. Both EMAs start at 0 and move 1% per batch.
    scale = PercentileScale(k=0.9, decay=0.99)
    s = torch.arange(101.0)
    assert scale.update(s) == 1.0  # max(1, 0.01 * 90 - 0.01 * 5 = 0.85)
    for _ in range(199):
        threshold = scale.update(s)
    assert torch.isclose(threshold, torch.tensor((1 - 0.99**200) * (90.0 - 5.0)))
    # Through the switch: returns ~N(0, 1) explore ~0.2% of steps once the EMAs settle (P90 - P5 = 2.93
    # standard deviations), returns ~N(50, 5) all of them (the threshold is a spread, not a level).
    gen = torch.Generator().manual_seed(0)
    for mean, std, fraction in ((0.0, 1.0, 0.0017), (50.0, 5.0, 1.0)):
        explorer = ExplorationReward(BehaviorConfig(name="sensei", threshold="scale", switch_on="return"))
        for _ in range(1000):
            ret = mean + std * torch.randn(15, 256, generator=gen)
            _, metrics = explorer.weights({}, {"r_sem": (ret, None)})
        assert torch.isclose(metrics["sensei/threshold"], torch.tensor(2.93 * std), rtol=0.02)
        assert abs(float(metrics["sensei/explore_fraction"]) - fraction) < 0.002


def test_weights_are_normalised_by_the_sum_of_explore_weights():
    cfg = BehaviorConfig(name="sensei", threshold="quantile", switch_on="reward", alpha_explore=0.3,
                         beta_explore=1.0, alpha_go=1.0, beta_go=0.1)
    explorer = ExplorationReward(cfg)  # normalize_weights is on by default
    assert explorer.explore_weights == pytest.approx({"r_sem": 0.3 / 1.3, "r_dis": 1.0 / 1.3})
    assert explorer.go_weights == pytest.approx({"r_sem": 1.0 / 1.3, "r_dis": 0.1 / 1.3})
    rewards, returns = _imagined()
    weights, metrics = explorer.weights(rewards, returns)
    explore = rewards["r_sem"] >= metrics["sensei/threshold"]
    assert torch.allclose(weights["r_dis"], torch.where(explore, 1.0 / 1.3, 0.1 / 1.3))
    # p2e: any beta gives weight 1 (only the ratio of weights matters); with chi the two share it.
    assert ExplorationReward(BehaviorConfig(name="p2e", beta=0.1)).weights({}, {})[0] == {"r_dis": 1.0}
    pokemon_p2e = ExplorationReward(BehaviorConfig(name="p2e", chi=1.0, beta=0.5)).weights({}, {})[0]
    assert pokemon_p2e == pytest.approx({"reward": 1.0 / 1.5, "r_dis": 0.5 / 1.5})
    with pytest.raises(ConfigError, match="normalize_weights"):
        ExplorationReward(BehaviorConfig(name="fixed", alpha_explore=-1.0, beta_explore=1.0))


def test_sources_and_weights_per_behaviour():
    assert reward_sources(BehaviorConfig(name="random")) == ()
    assert reward_sources(BehaviorConfig(name="dreamer")) == ("reward",)
    assert reward_sources(BehaviorConfig(name="p2e")) == ("r_dis",)
    assert source_weights(BehaviorConfig(name="p2e", chi=0.5, beta=2.0)) == {"reward": 0.5, "r_dis": 2.0}
    assert reward_sources(BehaviorConfig(name="sensei", chi=1.0)) == ("reward", "r_sem", "r_dis")
    # motif is SENSEI with beta = 0: no disagreement source, no ensemble, alpha_explore on r_sem.
    motif = BehaviorConfig(name="motif", alpha_explore=0.7)
    assert reward_sources(motif) == ("r_sem",) and not behavior_spec("motif").needs_ensemble
    assert source_weights(motif) == {"r_sem": 0.7}
    assert reward_head_gradient(BehaviorConfig(name="dreamer"))
    assert not reward_head_gradient(BehaviorConfig(name="sensei", chi=0.0))
    assert reward_head_gradient(BehaviorConfig(name="sensei", chi=1.0))


def test_fixed_has_no_switch():
    rewards, returns = _imagined()
    cfg = BehaviorConfig(name="fixed", chi=1.0, alpha_explore=0.2, beta_explore=0.8)
    explorer = ExplorationReward(cfg)
    assert explorer.threshold is None
    for scale in (1.0, 100.0):
        weights, metrics = explorer.weights({"r_sem": scale * rewards["r_sem"], "r_dis": rewards["r_dis"]}, returns)
        assert weights == pytest.approx({"reward": 0.5, "r_sem": 0.1, "r_dis": 0.4})  # w / 2.0
        assert set(metrics) == {"sensei/r_sem_spread"}  # no switch: only the head's spread is logged


def test_table_answers_what_each_behaviour_needs():
    needs = {name: (spec.needs_motif, spec.needs_ensemble, spec.switch) for name, spec in BEHAVIOR_TABLE.items()}
    assert needs == {"random": (False, False, False), "dreamer": (False, False, False),
                     "p2e": (False, True, False), "motif": (True, False, False),
                     "fixed": (True, True, False), "sensei": (True, True, True),
                     "ppo": (False, False, False), "rnd": (False, False, False)}
    assert [name for name, spec in BEHAVIOR_TABLE.items() if spec.model_free] == ["ppo", "rnd"]
    # A source weighted 0 everywhere is left out; a behaviour with none left acts at random.
    assert reward_sources(BehaviorConfig(name="fixed", beta_explore=0.0)) == ("r_sem",)
    assert reward_sources(BehaviorConfig(name="p2e", beta=0.0)) == ()
    assert reward_sources(BehaviorConfig(name="sensei", beta_go=0.0)) == ("r_sem", "r_dis")


def test_unknown_behaviour_names_the_closest_one():
    with pytest.raises(ConfigError, match="did you mean 'sensei'"):
        load_config("debug", ["behavior.name=sensie"])
    with pytest.raises(ConfigError, match="p2e"):
        behavior_spec("plan2explore")


def test_a_new_behaviour_is_one_table_entry(monkeypatch):
    import gymnasium as gym
    import numpy as np

    from sensei.agent import Agent

    monkeypatch.setitem(BEHAVIOR_TABLE, "curious", BehaviorSpec({"r_dis": 2.0, "reward": 0.5}))
    cfg = load_config("debug", ["behavior.name=curious", "agent.horizon=3", "agent.device=cpu"])
    obs_space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)})
    agent = Agent(obs_space, gym.spaces.Discrete(3), cfg)
    assert agent.ensemble is not None and agent.expl_ac.sources == ("r_dis", "reward")
    assert agent.world_model.head_grads["reward"]  # the policy maximises r: its head shapes the representation


def _switch_record(fraction, ret=-4.0, threshold=6.0):
    return {"train/expl/sensei/explore_fraction": fraction, "train/expl/sensei/threshold": threshold,
            "train/expl/return/r_sem": ret}


def test_switch_watch_warns_once_after_patience_records_in_one_mode():
    from sensei.agent.behaviors import SwitchWatch

    watch = SwitchWatch("scale", patience=3)
    assert watch.check({"train/wm/loss": 1.0}) is None  # no switch metrics: nothing to say
    assert watch.check(_switch_record(0.0)) is None
    assert watch.check(_switch_record(0.0)) is None
    text = watch.check(_switch_record(0.0))
    assert text is not None and "'go' mode" in text and "3 log intervals" in text
    assert "-4" in text and "behavior.threshold=quantile" in text  # the numbers and the fix
    assert watch.check(_switch_record(0.0)) is None  # once only


def test_switch_watch_resets_when_the_switch_moves():
    from sensei.agent.behaviors import SwitchWatch

    watch = SwitchWatch("quantile", patience=2)
    # never two stuck records of one mode in a row, nor two outside [0.05, 0.4] (k = 0.9)
    for fraction in (0.0, 0.1, 0.0, 0.2, 1.0, 0.1, 1.0):
        assert watch.check(_switch_record(fraction)) is None
    text = watch.check(_switch_record(1.0))
    assert text is not None and "'explore' mode" in text
    assert "behavior.threshold=quantile" not in text  # the hint is for the authors' scale threshold only
