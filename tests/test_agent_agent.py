"""The Agent end to end at debug size: train steps, acting, gradient flags, checkpoints."""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from sensei.agent import Agent
from sensei.config import load_config
from sensei.errors import SenseiError
from sensei.run import ActionCodec

B, T, A = 2, 8, 4
OBS_SPACE = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8),
                             "vector": gym.spaces.Box(0.0, 1.0, (1,), np.float32)})
BOX = gym.spaces.Box(np.array([-2.0, 0.0, -1.0], np.float32), np.array([2.0, 5.0, 1.0], np.float32))


def make_agent(behavior="sensei", act_space=None, *overrides, seed=0):
    torch.manual_seed(seed)
    cfg = load_config("debug", [f"behavior.name={behavior}", "agent.horizon=3", "agent.device=cpu",
                                "agent.ensemble_units=32", "agent.units=32", *overrides])
    return Agent(OBS_SPACE, act_space or gym.spaces.Discrete(A), cfg)


def make_batch(action_dim=A, discrete=True, seed=0):
    gen = torch.Generator().manual_seed(seed)
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    is_first[1, 5] = True  # an episode boundary inside a sequence
    if discrete:
        action = torch.nn.functional.one_hot(torch.randint(action_dim, (B, T), generator=gen), action_dim).float()
    else:
        action = torch.rand(B, T, action_dim, generator=gen) * 2 - 1
    action[is_first] = 0.0
    is_terminal = torch.zeros(B, T, dtype=torch.bool)
    is_terminal[1, 4] = True
    return {"image": torch.randint(0, 256, (B, T, 64, 64, 3), dtype=torch.uint8, generator=gen),
            "vector": torch.randint(0, 2, (B, T, 1), generator=gen).float(), "action": action,
            "reward": torch.randn(B, T, generator=gen), "is_first": is_first, "is_terminal": is_terminal,
            "r_sem": torch.randn(B, T, generator=gen)}


def obs(n, seed=0):
    rng = np.random.default_rng(seed)
    return {"image": rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8),
            "vector": rng.integers(0, 2, (n, 1)).astype(np.float32)}


@pytest.mark.parametrize("behavior,extra", [("random", ()), ("dreamer", ()), ("p2e", ("behavior.task_policy=true",)),
                                            ("sensei", ("behavior.switch_on=reward",)), ("sensei", ()),
                                            ("motif", ()), ("fixed", ("behavior.chi=1",))])
def test_train_step_metrics_are_finite(behavior, extra):
    agent = make_agent(behavior, None, *extra)
    metrics = agent.train_step(make_batch())
    assert metrics and all(np.isfinite(v) for v in metrics.values())
    assert ("ensemble/loss" in metrics) == (behavior in ("p2e", "sensei", "fixed"))
    assert ("expl/actor_loss" in metrics) == (behavior != "random")
    assert ("task/actor_loss" in metrics) == ("behavior.task_policy=true" in extra)
    if behavior == "sensei":
        assert "expl/sensei/quantile" in metrics


def test_continuous_actions_train_and_stay_in_bounds():
    agent = make_agent("p2e", BOX)
    assert agent.expl_ac.backprop
    metrics = agent.train_step(make_batch(3, discrete=False))
    assert all(np.isfinite(v) for v in metrics.values())
    state = agent.initial_state(64)
    actions, state = agent.act(obs(64), np.ones(64, bool), state)
    assert actions.shape == (64, 3) and actions.dtype == np.float32
    assert (actions >= -1.0).all() and (actions <= 1.0).all()  # the policy's normalised actions
    env_actions = np.stack([ActionCodec(BOX).to_env(a) for a in actions])
    assert (env_actions >= BOX.low).all() and (env_actions <= BOX.high).all()
    assert actions.std(0).min() > 0  # sampled, not constant


def test_action_codec_is_the_one_conversion_to_env_units():
    codec = ActionCodec(BOX)
    np.testing.assert_allclose(codec.to_env(np.array([-1.0, 0.0, 1.0], np.float32)), [-2.0, 2.5, 1.0])
    np.testing.assert_allclose(codec.to_env(np.array([3.0, -3.0, 0.5], np.float32)), [2.0, 0.0, 0.5])  # clipped
    rng = np.random.default_rng(0)
    random = codec.random(rng, 100)
    assert random.min() >= -1.0 and random.max() <= 1.0 and random.min() < -0.5  # normalised, like the policy's
    unbounded = ActionCodec(gym.spaces.Box(-np.inf, np.inf, (2,), np.float32))
    np.testing.assert_allclose(unbounded.to_env(np.array([0.3, -2.0], np.float32)), [0.3, -1.0], rtol=1e-6)
    discrete = ActionCodec(gym.spaces.Discrete(4))
    assert discrete.to_env(np.eye(4, dtype=np.float32)[2]) == 2


def test_world_model_loss_decreases_on_a_fixed_batch():
    agent = make_agent("p2e", None, "agent.model_lr=1e-3")
    batch = make_batch()
    losses = [agent.train_step(batch)["wm/loss"] for _ in range(6)]
    assert losses[-1] < 0.9 * losses[0]


def test_act_returns_one_hot_and_resets_state_on_first():
    agent = make_agent("sensei")
    state = agent.initial_state(5)
    first = np.ones(5, bool)
    actions, state = agent.act(obs(5), first, state)
    assert actions.shape == (5, A) and actions.dtype == np.float32
    assert set(np.unique(actions)) <= {0.0, 1.0} and (actions.sum(1) == 1).all()
    # A reset env forgets its history: same result as a fresh state.
    _, carried = agent.act(obs(5, seed=1), first, state)
    _, fresh = agent.act(obs(5, seed=1), first, agent.initial_state(5))
    assert torch.allclose(carried["deter"], fresh["deter"])
    _, continued = agent.act(obs(5, seed=1), np.zeros(5, bool), state)
    assert not torch.allclose(continued["deter"], fresh["deter"])
    eval_a, _ = agent.act(obs(5), first, agent.initial_state(5), mode="eval")
    assert (eval_a.sum(1) == 1).all()
    with pytest.raises(ValueError):
        agent.act(obs(5), first, state, mode="greedy")


def test_reward_head_gradient_stops_during_task_free_exploration():
    batch = None
    for behavior, flows in (("p2e", False), ("dreamer", True)):
        agent = make_agent(behavior)
        batch = batch or agent._prepare(make_batch())
        with torch.no_grad():  # the zero-initialised output layer would pass no gradient at all
            agent.world_model.heads["reward"].out.weight.normal_()
        _, parts, _ = agent.world_model.loss(batch)
        parts["reward"].backward()
        encoder_grad = sum(p.grad.abs().sum() for p in agent.world_model.encoder.parameters() if p.grad is not None)
        assert (encoder_grad > 0) == flows
    sensei = make_agent("sensei")
    assert sensei.heads == ("reward", "r_sem")
    _, parts, _ = sensei.world_model.loss(sensei._prepare(make_batch()))
    parts["r_sem"].backward()
    assert all(p.grad is None for p in sensei.world_model.rssm.parameters())


def test_missing_semantic_reward_is_a_clear_error():
    batch = make_batch()
    del batch["r_sem"]
    with pytest.raises(SenseiError, match="r_sem"):
        make_agent("sensei").train_step(batch)


def test_checkpoint_round_trip_gives_identical_actions_and_updates():
    agent = make_agent("sensei", None, "behavior.task_policy=true")
    batch = make_batch()
    for _ in range(2):
        agent.train_step(batch)
    buffer = io.BytesIO()
    torch.save(agent.checkpoint_state(), buffer)
    buffer.seek(0)
    restored = make_agent("sensei", None, "behavior.task_policy=true", seed=123)
    restored.load_checkpoint_state(torch.load(buffer, weights_only=False))
    assert restored.train_steps == 2
    assert torch.equal(restored.exploration_reward.quantile.value, agent.exploration_reward.quantile.value)
    for mode in ("explore", "task", "eval"):
        outputs = []
        for a in (agent, restored):
            torch.manual_seed(7)
            outputs.append(a.act(obs(3), np.ones(3, bool), a.initial_state(3), mode=mode)[0])
        assert np.array_equal(outputs[0], outputs[1])
    torch.manual_seed(8)
    after_original = agent.train_step(batch)
    torch.manual_seed(8)
    after_restored = restored.train_step(batch)
    assert after_original == after_restored  # optimizer moments and normalisers came back too


def test_save_then_load_gives_the_same_agent(tmp_path):
    agent = make_agent("p2e", BOX)
    batch = make_batch(3, discrete=False)
    agent.train_step(batch)
    agent.save(tmp_path / "agent.pt")
    assert [p.name for p in tmp_path.iterdir()] == ["agent.pt"]  # written atomically, no leftovers
    restored = Agent.load(tmp_path / "agent.pt", device="cpu")
    assert restored.train_steps == 1 and restored.act_space == BOX and restored.cfg.behavior.name == "p2e"
    assert set(restored.optimizers) == set(agent.optimizers) == {"world_model", "ensemble", "expl_ac.actor",
                                                                "expl_ac.critic"}
    for a in (agent, restored):
        torch.manual_seed(3)
        a.last = a.train_step(batch)
    assert agent.last == restored.last
    with pytest.raises(SenseiError, match="Agent.save"):
        Agent.load(tmp_path / "missing.pt")


def test_checkpoint_from_another_config_is_refused():
    state = make_agent("p2e").checkpoint_state()
    with pytest.raises(SenseiError, match="config"):
        make_agent("sensei").load_checkpoint_state(state)
