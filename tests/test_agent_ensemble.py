"""Plan2Explore ensemble: stacked members equal separate MLPs; disagreement rises off the training data."""

import torch
import torch.nn.functional as F

from sensei.agent.ensemble import Ensemble


def test_stacked_members_match_one_mlp_each():
    torch.manual_seed(0)
    ens = Ensemble(size=3, inp=7, out=5, units=16, layers=2)
    with torch.no_grad():
        for p in list(ens.norm_weights) + list(ens.norm_biases) + [ens.out_bias]:
            p.normal_()
    x = torch.randn(11, 7)
    out = ens(x)
    assert out.shape == (3, 11, 5)
    for e in range(3):
        h = x
        for w, nw, nb in zip(ens.weights, ens.norm_weights, ens.norm_biases):
            h = F.silu(F.layer_norm(h @ w[e], (16,), nw[e, 0], nb[e, 0]))
        assert torch.allclose(out[e], h @ ens.out_weight[e] + ens.out_bias[e, 0], atol=1e-5)
    assert torch.allclose(ens.disagreement(x, chunk=4), out.var(0, unbiased=False).mean(-1), atol=1e-6)


def test_disagreement_higher_off_training_data():
    torch.manual_seed(0)
    ens = Ensemble(size=5, inp=12, out=16, units=64, layers=2)
    train_x = torch.randn(256, 12)
    mixing = torch.randn(12, 16)
    train_y = torch.softmax(train_x @ mixing, -1)  # probability-like targets, as the next-latent probs
    opt = torch.optim.Adam(ens.parameters(), lr=3e-3)
    first_loss = None
    for _ in range(300):
        opt.zero_grad()
        loss = ens.loss(train_x, train_y)
        loss.backward()
        opt.step()
        first_loss = first_loss if first_loss is not None else loss.item()
    assert loss.item() < 0.2 * first_loss
    with torch.no_grad():
        on_data = ens.disagreement(train_x).mean()
        off_data = ens.disagreement(3.0 * torch.randn(256, 12) + 4.0).mean()
    assert off_data > 3.0 * on_data


def test_masked_loss_ignores_invalid_rows():
    torch.manual_seed(0)
    ens = Ensemble(size=2, inp=3, out=2, units=8, layers=1)
    x, y = torch.randn(6, 3), torch.randn(6, 2)
    mask = torch.tensor([True, True, False, True, False, False])
    assert torch.allclose(ens.loss(x, y, mask), ens.loss(x[mask], y[mask]))
    y_changed = y.clone()
    y_changed[~mask] = 100.0
    assert torch.allclose(ens.loss(x, y_changed, mask), ens.loss(x, y, mask))
