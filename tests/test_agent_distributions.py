"""symlog / twohot / categorical helpers and DreamerV3's KL balancing with free nats."""

import torch

from sensei.agent.distributions import TwoHot, categorical_kl, sample_onehot, symexp, symlog, unimix_probs
from sensei.agent.world_model import kl_balanced_loss


def test_symlog_symexp_are_inverse():
    x = torch.tensor([-1e6, -123.4, -1.0, -1e-3, 0.0, 1e-3, 0.5, 7.0, 1e6], dtype=torch.float64)
    assert torch.allclose(symexp(symlog(x)), x, rtol=1e-10)
    assert torch.allclose(symlog(symexp(x[2:-2])), x[2:-2], rtol=1e-10)
    assert symlog(torch.tensor(-3.0)) == -symlog(torch.tensor(3.0))


def test_twohot_round_trip_and_weights():
    twohot = TwoHot(255)
    x = torch.tensor([-1000.0, -3.3, -0.01, 0.0, 0.2, 1.0, 42.0, 12345.0])
    code = twohot.encode(x)
    assert code.shape == (8, 255)
    assert torch.allclose(code.sum(-1), torch.ones(8))
    assert ((code > 0).sum(-1) <= 2).all()
    # Decoding the code as logits of a point mass recovers the value.
    assert torch.allclose(twohot.decode(torch.log(code + 1e-30)), x, rtol=1e-4, atol=1e-4)


def test_twohot_clips_outside_bins():
    twohot = TwoHot(11, low=-2.0, high=2.0)
    big = torch.tensor([1e9, -1e9])
    code = twohot.encode(big)
    assert code[0, -1] == 1.0 and code[1, 0] == 1.0
    assert torch.allclose(twohot.decode(torch.log(code + 1e-30)), symexp(torch.tensor([2.0, -2.0])))


def test_twohot_loss_is_cross_entropy_minimised_at_target():
    twohot = TwoHot(41, low=-5, high=5)
    target = torch.tensor([2.5])
    logits = torch.zeros(1, 41, requires_grad=True)
    opt = torch.optim.Adam([logits], lr=0.1)
    for _ in range(300):
        opt.zero_grad()
        twohot.loss(logits, target).sum().backward()
        opt.step()
    assert abs(twohot.decode(logits).item() - 2.5) < 0.05


def test_unimix_and_onehot_sample():
    probs = unimix_probs(torch.tensor([[100.0, 0.0, 0.0, 0.0]]), 0.01)
    assert torch.allclose(probs.sum(-1), torch.ones(1))
    assert torch.isclose(probs[0, 1], torch.tensor(0.01 / 4))
    torch.manual_seed(0)
    dist = torch.tensor([0.1, 0.2, 0.7])
    samples = sample_onehot(dist.expand(20000, 3))
    assert torch.equal(samples.sum(-1), torch.ones(20000))
    assert ((samples == 0) | (samples == 1)).all()
    assert torch.allclose(samples.mean(0), dist, atol=0.015)
    # Straight-through: the sample's gradient is the gradient of the probabilities.
    logits = torch.randn(5, 3, requires_grad=True)
    values = torch.tensor([1.0, 2.0, 3.0])
    (sample_onehot(torch.softmax(logits, -1)) * values).sum().backward()
    expected = torch.autograd.grad((torch.softmax(logits, -1) * values).sum(), logits)[0]
    assert torch.allclose(logits.grad, expected)


def _log_probs(logits):
    return torch.log_softmax(logits, -1)


def test_kl_below_free_nats_is_constant_without_gradient():
    post_logits = torch.zeros(3, 4, 5, requires_grad=True)
    prior_logits = (0.01 * torch.randn(3, 4, 5)).requires_grad_()
    loss, dyn, rep = kl_balanced_loss(_log_probs(post_logits), _log_probs(prior_logits), 1.0, 0.5, 0.1)
    assert (dyn < 1.0).all() and (rep < 1.0).all()
    assert torch.allclose(loss, torch.full((3,), 0.5 * 1.0 + 0.1 * 1.0))
    loss.sum().backward()
    assert post_logits.grad.abs().max() == 0 and prior_logits.grad.abs().max() == 0


def test_kl_above_free_nats_balances_dyn_and_rep():
    torch.manual_seed(1)
    post_logits = (3 * torch.randn(2, 8, 6)).requires_grad_()
    prior_logits = (3 * torch.randn(2, 8, 6)).requires_grad_()
    loss, dyn, rep = kl_balanced_loss(_log_probs(post_logits), _log_probs(prior_logits), 1.0, 0.5, 0.1)
    kl = categorical_kl(_log_probs(post_logits), _log_probs(prior_logits))
    assert (kl > 1.0).all()
    assert torch.allclose(dyn, kl) and torch.allclose(rep, kl)
    assert torch.allclose(loss, 0.6 * kl)
    loss.sum().backward()
    # The prior learns only from the dyn term, the posterior only from the rep term.
    grad_post, grad_prior = torch.autograd.grad(kl.sum(), [post_logits, prior_logits])
    assert torch.allclose(prior_logits.grad, 0.5 * grad_prior, atol=1e-6)
    assert torch.allclose(post_logits.grad, 0.1 * grad_post, atol=1e-6)


def test_twohot_loss_equals_cross_entropy_with_the_code():
    twohot = TwoHot(255)
    logits = torch.randn(6, 255)
    x = torch.tensor([-1e5, -2.0, 0.0, 0.3, 17.0, 1e9])
    expected = -(twohot.encode(x) * torch.log_softmax(logits, -1)).sum(-1)
    assert torch.allclose(twohot.loss(logits, x), expected, atol=1e-5)
