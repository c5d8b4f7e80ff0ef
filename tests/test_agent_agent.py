"""The Agent end to end at debug size: train steps, acting, gradient flags, checkpoints."""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from sensei.agent import Agent
from sensei.agent.behaviors import imagined_rewards
from sensei.agent.ensemble import transition_pairs
from sensei.config import load_config
from sensei.envs.codec import ActionCodec
from sensei.errors import SenseiError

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
        assert {"expl/sensei/threshold", "expl/sensei/explore_fraction"} <= set(metrics)
    if behavior != "random":  # the balance of the sources is visible in the logs
        sources = agent.expl_ac.sources
        for key in ("reward", "reward_std", "return_scale", "adv_abs", "adv_share"):
            assert all(f"expl/{key}/{src}" in metrics for src in sources)
        assert abs(sum(metrics[f"expl/adv_share/{src}"] for src in sources) - 1.0) < 1e-5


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


def test_a_head_fit_is_zero_for_a_constant_head_even_up_to_rounding():
    from sensei.agent.world_model import _correlation

    target = torch.linspace(-1.0, 2.0, 96)
    assert float(_correlation(2.0 * target + 1.0, target)) == pytest.approx(1.0)
    assert float(_correlation(-target, target)) == pytest.approx(-1.0)
    assert float(_correlation(torch.zeros(96), target)) == 0.0
    # a zero-initialised head decodes to 0 up to float error: its "fit" is no fit, not the noise's correlation
    rounding = torch.zeros(96) + 1e-8 * target
    assert float(_correlation(rounding, target)) == 0.0
    assert float(_correlation(target, torch.full((96,), 3.0))) == 0.0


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
    threshold = agent.exploration_reward.threshold.state_dict()
    assert threshold and all(torch.equal(v, restored.exploration_reward.threshold.state_dict()[k])
                             for k, v in threshold.items())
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


def test_imagination_lines_up_rewards_weights_and_continues_with_actions():
    agent = make_agent("sensei")
    with torch.no_grad():  # non-zero heads, so that reading a head at the wrong step would show
        for head in (agent.world_model.heads["r_sem"], agent.world_model.cont_head):
            head.out.weight.normal_()
    deter, stoch = agent.world_model.rssm.initial(5, agent.device)
    stoch = torch.nn.functional.one_hot(torch.randint(32, (5, 32)), 32).flatten(1).float()
    start = {"deter": torch.randn(5, 64), "stoch": stoch, "cont": torch.tensor([1.0, 1.0, 0.0, 1.0, 1.0])}
    seen, chosen = [], []

    class Recorder(torch.nn.Module):  # an actor that remembers which state each action was chosen in
        def sample(self, feat, with_entropy=False):
            seen.append(feat.dense())
            chosen.append(torch.nn.functional.one_hot(torch.randint(A, (5,)), A).float())
            return chosen[-1], None

    with torch.no_grad():
        traj = agent.world_model.imagine(Recorder(), start, backprop=False, cont_mode=True)
        feat = traj["feat"].dense()  # (H+1, N, F): s_0..s_H
        rewards = imagined_rewards(("r_sem", "r_dis"), agent.world_model, agent.ensemble, traj)
        H = agent.cfg.agent.horizon
        assert feat.shape[0] == H + 1 and traj["action"].shape[0] == H
        for t in range(H):
            assert torch.equal(seen[t], feat[t]) and torch.equal(traj["action"][t], chosen[t])  # a_t chosen in s_t
            # r_sem of transition t is the head at s_{t+1}; r_dis is the ensemble on (h_t, z_t, a_t).
            assert torch.allclose(rewards["r_sem"][t], agent.world_model.predict("r_sem", feat[t + 1]))
            h_t, z_t = feat[t, :, :64], feat[t, :, 64:]
            r_dis = agent.ensemble.disagreement(torch.cat([h_t, chosen[t]], -1), agent.ensemble.stoch_index(z_t))
            assert torch.allclose(rewards["r_dis"][t], r_dis, atol=1e-6)
            # cont[t] belongs to s_{t+1}; with the authors' mode it is 0/1.
            assert torch.equal(traj["cont"][t], (agent.world_model.continuation(feat[t + 1]) > 0.5).float())
        # weight[t]: discounted probability of reaching s_t, from the start state's own continue flag.
        reach = torch.cat([start["cont"][None], agent.cfg.agent.discount * traj["cont"][:-1]])
        assert torch.allclose(traj["weight"], torch.cumprod(reach, 0))
        assert (traj["weight"][:, 2] == 0).all()  # a terminal start state contributes nothing


def test_ensemble_learns_next_sample_from_state_and_the_action_taken_there():
    deter = torch.arange(2 * 4, dtype=torch.float32).view(2, 4, 1)  # h of (b, t) = 4b + t
    stoch = torch.nn.functional.one_hot(torch.tensor([[0, 1, 2, 0], [1, 2, 0, 1]]), 3).float()  # (2, 4, 3)
    action = 10.0 + deter  # stored with the observation it led to
    is_first = torch.tensor([[True, False, True, False], [True, False, False, False]])
    pairs = transition_pairs(deter, stoch, action, is_first)
    # Row (b, t) = (h_t, a_t = action[:, t+1]) -> z_{t+1}, flattened b-major.
    assert pairs["dense"].tolist() == [[0, 11], [1, 12], [2, 13], [4, 15], [5, 16], [6, 17]]
    assert torch.equal(pairs["stoch"], stoch[:, :-1].flatten(0, 1))
    assert torch.equal(pairs["target"], stoch[:, 1:].flatten(0, 1))
    # (0, 1) -> (0, 2) crosses into a new episode: masked out.
    assert pairs["valid"].tolist() == [True, False, True, True, True, True]


def test_behavior_entropy_weights_the_exploration_actor_only():
    def actor_loss(agent, ac):
        gen = torch.Generator().manual_seed(0)
        feat = torch.randn(4, 3, agent.world_model.feat_dim, generator=gen)
        action = torch.nn.functional.one_hot(torch.randint(A, (3, 3), generator=gen), A).float()
        zeros = torch.zeros(3, 3)
        loss, entropy = ac.actor_loss({"feat": feat, "action": action}, zeros, torch.ones(3, 3))
        return float(loss.detach()), float(entropy.detach().mean())

    default, weighted = make_agent("p2e", None, "behavior.task_policy=true"), make_agent(
        "p2e", None, "behavior.task_policy=true", "behavior.entropy=0.5")
    (loss_d, ent_d), (loss_w, ent_w) = actor_loss(default, default.expl_ac), actor_loss(weighted, weighted.expl_ac)
    assert ent_d == pytest.approx(ent_w) and ent_d > 0  # the same actor (same seed), zero advantages
    assert loss_d == pytest.approx(-3e-4 * ent_d, rel=1e-4) and loss_w == pytest.approx(-0.5 * ent_w, rel=1e-4)
    # The task policy beside it, and dreamer's policy (the task policy itself), keep agent.entropy.
    assert actor_loss(weighted, weighted.task_ac)[0] == pytest.approx(-3e-4 * actor_loss(weighted, weighted.task_ac)[1])
    dreamer = make_agent("dreamer", None, "behavior.entropy=0.5")
    assert actor_loss(dreamer, dreamer.expl_ac)[0] == pytest.approx(-3e-4 * actor_loss(dreamer, dreamer.expl_ac)[1])


def test_behavior_unimix_mixes_uniform_into_the_exploration_actor_only():
    from sensei.agent.distributions import unimix_logits

    agent = make_agent("p2e", None, "behavior.task_policy=true", "behavior.unimix=0.5")
    feat = torch.randn(64, agent.world_model.feat_dim) * 10.0
    with torch.no_grad():  # huge logits: without mixing, near one-hot
        agent.expl_ac.actor.net.out.weight.mul_(1e3)
        raw = agent.expl_ac.actor.net(feat)
    assert float(torch.softmax(raw.float(), -1).min()) < 1e-3  # unmixed, some actions would all but vanish
    expl = unimix_logits(raw, agent.expl_ac.actor.unimix).exp()
    assert agent.expl_ac.actor.unimix == 0.5 and agent.task_ac.actor.unimix == 0.01  # the task actor: agent.unimix
    assert float(expl.min()) >= 0.5 / A - 1e-6  # every action keeps at least half of its uniform share
    _, entropy = agent.expl_ac.actor.log_prob_entropy(feat, torch.eye(A)[torch.zeros(64, dtype=torch.long)])
    assert float(entropy.detach().min()) > 0.5 * np.log(A) - 1e-3  # the mixture's entropy is bounded below
    actions = torch.stack([agent.expl_ac.actor.sample(feat[:1])[0][0] for _ in range(400)])
    assert int((actions.sum(0) > 0).sum()) == A  # acting samples the mixture: every action comes up
    assert make_agent("dreamer", None, "behavior.unimix=0.5").expl_ac.actor.unimix == 0.01  # dreamer: the task policy
