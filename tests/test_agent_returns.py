"""lambda-returns, percentile return normalisation, per-source advantages and the actor loss."""

import copy

import torch

from sensei.agent.actor_critic import ActorCritic, ReturnNormalizer, combine_advantages, lambda_return
from sensei.config import load_config


def test_lambda_return_by_hand():
    rewards = torch.tensor([[1.0], [2.0], [3.0]])
    conts = torch.tensor([[1.0], [0.0], [1.0]])  # s_2 is terminal: nothing after it counts for R_1
    values = torch.tensor([[10.0], [20.0], [30.0], [40.0]])
    returns = lambda_return(rewards, conts, values, discount=0.5, lambda_=0.5)
    r2 = 3.0 + 0.5 * 1.0 * (0.5 * 40.0 + 0.5 * 40.0)
    r1 = 2.0 + 0.5 * 0.0 * (0.5 * 30.0 + 0.5 * r2)
    r0 = 1.0 + 0.5 * 1.0 * (0.5 * 20.0 + 0.5 * r1)
    assert torch.allclose(returns.squeeze(-1), torch.tensor([r0, r1, r2]))


def test_lambda_one_is_discounted_sum_and_zero_is_td():
    rewards, conts, values = torch.rand(4, 2), torch.ones(4, 2), torch.rand(5, 2)
    mc = lambda_return(rewards, conts, values, discount=0.9, lambda_=1.0)
    expected = values[-1]
    for t in reversed(range(4)):
        expected = rewards[t] + 0.9 * expected
    assert torch.allclose(mc[0], expected)
    td = lambda_return(rewards, conts, values, discount=0.9, lambda_=0.0)
    assert torch.allclose(td, rewards + 0.9 * values[1:])


def test_return_normalizer_ema_of_percentiles():
    norm = ReturnNormalizer(5.0, 95.0, decay=0.99)
    first = torch.arange(101.0)  # 5th percentile 5, 95th 95
    norm.update(first)
    assert torch.isclose(norm.low, torch.tensor(0.01 * 5.0)) and torch.isclose(norm.high, torch.tensor(0.01 * 95.0))
    assert norm.scale() == 1.0  # max(1, 0.9): small returns are not scaled up
    norm.update(100.0 * first)
    low, high = 0.99 * 0.05 + 0.01 * 500.0, 0.99 * 0.95 + 0.01 * 9500.0
    assert torch.isclose(norm.low, torch.tensor(low)) and torch.isclose(norm.high, torch.tensor(high))
    assert torch.isclose(norm.scale(), torch.tensor(high - low))


def test_combine_advantages_with_per_step_weights():
    adv = {"a": torch.tensor([[1.0, 2.0]]), "b": torch.tensor([[10.0, 20.0]])}
    weights = {"a": 0.5, "b": torch.tensor([[1.0, 0.0]])}
    assert torch.allclose(combine_advantages(adv, weights), torch.tensor([[10.5, 1.0]]))


def _actor_critic(discrete=True):
    cfg = load_config("debug").agent
    torch.manual_seed(0)
    return ActorCritic(feat_dim=6, action_dim=3, discrete=discrete, sources=("r_sem", "r_dis"), cfg=cfg), cfg


def _update(ac, traj, returns, weights):
    opts = ac.optimizers()  # the agent owns these; a test makes fresh ones
    return ac.update(traj, returns, weights, opts["actor"], opts["critic"])


def _traj(H=4, N=5, A=3, discrete=True):
    torch.manual_seed(2)
    action = torch.nn.functional.one_hot(torch.randint(A, (H, N)), A).float() if discrete else torch.rand(H, N, A)
    return {"feat": torch.randn(H + 1, N, 6), "action": action, "cont": torch.ones(H, N),
            "weight": torch.rand(H, N)}


def test_actor_advantage_is_weighted_sum_of_normalised_advantages():
    ac, cfg = _actor_critic()
    traj = _traj()
    returns = {"r_sem": (50.0 * torch.randn(4, 5), torch.randn(5, 5)),
               "r_dis": (0.1 * torch.randn(4, 5), torch.randn(5, 5))}
    weights = {"r_sem": (torch.rand(4, 5) > 0.5).float(), "r_dis": 0.3}
    reference = copy.deepcopy(ac)
    metrics = _update(ac, traj, returns, weights)

    expected_adv = 0.0
    for name, (ret, value) in returns.items():
        reference.normalizers[name].update(ret)
        scale = reference.normalizers[name].scale()
        expected_adv = expected_adv + weights[name] * (ret - value[:-1]) / scale
    assert reference.normalizers["r_sem"].scale() > 1.0  # the big source really is rescaled
    log_prob, entropy = reference.actor.log_prob_entropy(traj["feat"][:-1], traj["action"])
    expected_loss = -(traj["weight"] * (log_prob * expected_adv + cfg.entropy * entropy)).mean()
    assert torch.isclose(metrics["actor_loss"], expected_loss, rtol=1e-5)
    for name in returns:
        assert torch.equal(ac.normalizers[name].high, reference.normalizers[name].high)


def test_update_moves_critics_and_slow_critics():
    ac, _ = _actor_critic()
    traj = _traj()
    before = [p.clone() for p in ac.slow_critics.parameters()]
    critic_before = [p.clone() for p in ac.critics.parameters()]
    returns = ac.returns(traj, {"r_sem": torch.ones(4, 5), "r_dis": torch.ones(4, 5)})
    _update(ac, traj, returns, {"r_sem": 1.0, "r_dis": 1.0})
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, ac.critics.parameters()))
    # The slow copy moved towards the critic by slow_critic_fraction.
    for old, slow, new in zip(before, ac.slow_critics.parameters(), ac.critics.parameters()):
        assert torch.allclose(slow, 0.98 * old + 0.02 * new, atol=1e-6)


def test_backprop_actor_gets_gradient_through_returns():
    ac, _ = _actor_critic(discrete=False)
    assert ac.backprop
    traj = _traj(discrete=False)
    action, entropy = ac.actor.sample(traj["feat"][:-1], with_entropy=True)
    reward = action.sum(-1)  # a reward that depends on the action
    traj = dict(traj, action=action, entropy=entropy)
    returns = ac.returns(traj, {"r_sem": reward, "r_dis": torch.zeros_like(reward)})
    assert returns["r_sem"][0].requires_grad
    before = [p.clone() for p in ac.actor.parameters()]
    _update(ac, traj, returns, {"r_sem": 1.0, "r_dis": 1.0})
    assert any(not torch.equal(a, b) for a, b in zip(before, ac.actor.parameters()))
