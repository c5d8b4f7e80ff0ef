"""Plan2Explore ensemble: stacked members equal separate MLPs; disagreement rises off the training data."""

import torch
import torch.nn.functional as F

from sensei.agent.ensemble import Ensemble

STOCH, CLASSES = 3, 4


def _inputs(n, dense_dim, scale=1.0, shift=0.0, seed=0):
    gen = torch.Generator().manual_seed(seed)
    dense = scale * torch.randn(n, dense_dim, generator=gen) + shift
    index = torch.randint(CLASSES, (n, STOCH), generator=gen)
    return dense, index


def test_stacked_members_match_one_mlp_each():
    torch.manual_seed(0)
    ens = Ensemble(size=3, dense_dim=7, stoch=STOCH, classes=CLASSES, units=16, layers=2, measure="variance")
    with torch.no_grad():
        for p in list(ens.norm_weights) + list(ens.norm_biases) + [ens.out_bias]:
            p.normal_()
    dense, index = _inputs(11, 7)
    onehot = F.one_hot(index, CLASSES).flatten(1).float()  # (11, STOCH*CLASSES)
    out = ens(dense, index)
    assert out.shape == (3, 11, STOCH * CLASSES)
    assert torch.equal(ens.stoch_index(onehot), index)
    for e in range(3):
        cols = slice(e * 16, (e + 1) * 16)
        first = torch.cat([ens.dense_weight[:, cols], ens.stoch_weight[:, cols]])  # a plain (in, units) layer
        h = F.silu(F.layer_norm(torch.cat([dense, onehot], -1) @ first, (16,), ens.norm_weights[0][e, 0],
                                ens.norm_biases[0][e, 0]))
        h = F.silu(F.layer_norm(h @ ens.weights[0][e], (16,), ens.norm_weights[1][e, 0], ens.norm_biases[1][e, 0]))
        assert torch.allclose(out[e], h @ ens.out_weight[e] + ens.out_bias[e, 0], atol=1e-5)
    expected = out.var(0, unbiased=False).mean(-1)
    assert torch.allclose(ens.disagreement(dense, index, chunk=4), expected, atol=1e-6)
    ens.measure = "std"
    assert torch.allclose(ens.disagreement(dense, index, chunk=4), out.std(0, unbiased=False).mean(-1), atol=1e-6)


def test_std_and_variance_by_hand():
    # Output weights 0: each member predicts its bias. Members disagree by 0.06 on the first dim only.
    ens = Ensemble(size=2, dense_dim=2, stoch=1, classes=2, units=4, layers=1)
    with torch.no_grad():
        ens.out_weight.zero_()
        ens.out_bias.copy_(torch.tensor([[[0.00, 0.2]], [[0.06, 0.2]]]))
    dense, index = _inputs(3, 2)
    index = index[:, :1] % 2
    assert torch.allclose(ens.disagreement(dense, index), torch.full((3,), 0.015))  # mean over dims of std (0.03, 0)
    ens.measure = "variance"
    assert torch.allclose(ens.disagreement(dense, index), torch.full((3,), 4.5e-4))  # variance (9e-4, 0): 30x less


def test_disagreement_higher_off_training_data():
    torch.manual_seed(0)
    ens = Ensemble(size=5, dense_dim=12, stoch=STOCH, classes=CLASSES, units=64, layers=2)
    train_dense, train_index = _inputs(256, 12)
    mixing = torch.randn(12, STOCH * CLASSES)
    # Next-latent-like targets: per-latent class probabilities that depend on the input.
    train_y = torch.softmax((train_dense @ mixing).unflatten(-1, (STOCH, CLASSES)), -1).flatten(1)
    opt = torch.optim.Adam(ens.parameters(), lr=3e-3)
    first_loss = None
    for _ in range(300):
        opt.zero_grad()
        loss = ens.loss(train_dense, train_index, train_y)
        loss.backward()
        opt.step()
        first_loss = first_loss if first_loss is not None else loss.item()
    assert loss.item() < 0.2 * first_loss
    with torch.no_grad():
        on_data = ens.disagreement(train_dense, train_index).mean()
        off_data = ens.disagreement(*_inputs(256, 12, scale=3.0, shift=4.0, seed=1)).mean()
    assert off_data > 3.0 * on_data


def test_masked_loss_ignores_invalid_rows():
    torch.manual_seed(0)
    ens = Ensemble(size=2, dense_dim=3, stoch=STOCH, classes=CLASSES, units=8, layers=1)
    dense, index = _inputs(6, 3)
    y = torch.randn(6, STOCH * CLASSES)
    mask = torch.tensor([True, True, False, True, False, False])
    assert torch.allclose(ens.loss(dense, index, y, mask), ens.loss(dense[mask], index[mask], y[mask]))
    y_changed = y.clone()
    y_changed[~mask] = 100.0
    assert torch.allclose(ens.loss(dense, index, y_changed, mask), ens.loss(dense, index, y, mask))


def test_latent_features_match_dense_features_in_every_head():
    from sensei.agent.nets import MLP, LatentFeat

    torch.manual_seed(0)
    mlp = MLP(5 + STOCH * CLASSES, 16, 2, 3)
    deter = torch.randn(2, 6, 5)
    index = torch.randint(CLASSES, (2, 6, STOCH))
    latent = LatentFeat(deter, index, CLASSES)
    dense = latent.dense()
    assert dense.shape == (2, 6, 5 + STOCH * CLASSES)
    assert torch.equal(LatentFeat.from_dense(deter, dense[..., 5:], CLASSES).index, index)
    assert torch.allclose(mlp(latent), mlp(dense), atol=1e-5)
    assert torch.allclose(mlp(latent[1:, 2:]), mlp(dense[1:, 2:]), atol=1e-5)
    # Gradients reach the first layer's weights the same way.
    grad_latent = torch.autograd.grad(mlp(latent).sum(), mlp.hidden[0].weight)[0]
    grad_dense = torch.autograd.grad(mlp(dense).sum(), mlp.hidden[0].weight)[0]
    assert torch.allclose(grad_latent, grad_dense, atol=1e-4)
