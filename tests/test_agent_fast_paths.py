"""The fast paths of the agent (bf16, split first layers, fused losses) compute what the plain ones do."""

import torch

from sensei.agent.distributions import mode_onehot, sample_onehot
from sensei.agent.nets import MLP, ConvEncoder, LatentFeat

STOCH, CLASSES = 4, 6


def bf16():
    return torch.autocast("cpu", dtype=torch.bfloat16)


def test_latent_first_layer_under_bf16_matches_fp32_values_and_gradients():
    torch.manual_seed(0)
    mlp = MLP(5 + STOCH * CLASSES, 32, 2, 3)
    latent = LatentFeat(torch.randn(7, 5), torch.randint(CLASSES, (7, STOCH)), CLASSES)
    reference = mlp(latent.dense())
    grad_reference = torch.autograd.grad(reference.sum(), mlp.hidden[0].weight)[0]
    with bf16():
        with torch.no_grad():  # embedding_bag on the bf16 weight
            out_no_grad = mlp(latent)
        out = mlp(latent)  # the dense one-hot matmul (a gradient is wanted)
        grad = torch.autograd.grad(out.float().sum(), mlp.hidden[0].weight)[0]
    assert out.dtype == out_no_grad.dtype == torch.bfloat16
    for value in (out, out_no_grad):
        assert torch.allclose(value.float(), reference, atol=0.05, rtol=0.05)
    assert grad.dtype == torch.float32  # parameters and their gradients stay fp32
    assert torch.allclose(grad, grad_reference, atol=0.05, rtol=0.05)
    assert torch.equal(grad[:, 5:] != 0, grad_reference[:, 5:] != 0)  # only the sampled classes' rows


def test_from_dense_reads_the_class_of_straight_through_samples():
    torch.manual_seed(0)
    probs = torch.softmax(torch.randn(3, 5, STOCH, CLASSES), -1).requires_grad_(True)
    sample = sample_onehot(probs)
    latent = LatentFeat.from_dense(torch.zeros(3, 5, 2), sample.flatten(-2), CLASSES)
    assert torch.equal(latent.index, sample.detach().argmax(-1))
    with torch.no_grad():
        plain = sample_onehot(probs)
    assert set(plain.unique().tolist()) == {0.0, 1.0} and torch.equal(plain.sum(-1), torch.ones(3, 5, STOCH))
    mode = mode_onehot(torch.log(probs))
    assert torch.equal(mode.argmax(-1), probs.argmax(-1)) and not mode.requires_grad


def test_encoder_takes_uint8_straight_to_bf16():
    torch.manual_seed(0)
    encoder = ConvEncoder(4)
    image = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    reference = encoder(image)
    with bf16():
        out = encoder(image)
    assert out.dtype == torch.bfloat16
    assert torch.allclose(out.float(), reference, atol=0.1, rtol=0.05)
    # The first conv sees exactly rounded bf16 pixels, (x - 127.5) / 255.
    seen = []
    hook = encoder.net[0].register_forward_pre_hook(lambda module, args: seen.append(args[0]))
    with bf16():
        encoder(image)
    hook.remove()
    expected = (image.permute(0, 3, 1, 2).double() / 255.0 - 0.5).to(torch.bfloat16)
    assert seen[0].dtype == torch.bfloat16 and torch.equal(seen[0], expected)


def test_observe_matches_the_step_by_step_filter():
    from sensei.agent.world_model import RSSM
    from sensei.config import AgentConfig

    cfg = AgentConfig(size="debug", stoch=STOCH, classes=CLASSES)
    cfg.deter, cfg.units, cfg.layers, cfg.cnn_depth = 16, 12, 1, 4
    torch.manual_seed(0)
    rssm = RSSM(embed_dim=10, action_dim=3, cfg=cfg)
    embed = torch.randn(2, 5, 10, requires_grad=True)
    action = torch.randn(2, 5, 3)
    is_first = torch.zeros(2, 5, dtype=torch.bool)
    is_first[:, 0] = True
    is_first[1, 3] = True  # an episode boundary inside the sequence
    torch.manual_seed(1)
    deter, stoch, probs = rssm.observe(embed, action, is_first)
    torch.manual_seed(1)  # the same uniforms for the samples
    h, z = rssm.initial(2, embed.device)
    keep = (~is_first).float().unsqueeze(-1)
    for t in range(5):
        h = rssm.dynamics(h * keep[:, t], z * keep[:, t], action[:, t] * keep[:, t])
        p = rssm.posterior(h, embed[:, t])
        z = rssm.sample(p)
        assert torch.allclose(deter[:, t], h, atol=1e-5) and torch.allclose(probs[:, t], p, atol=1e-5)
        assert torch.equal(stoch[:, t], z)
    grad = torch.autograd.grad(deter.sum() + probs.sum(), embed)[0]
    assert grad.shape == embed.shape and grad[:, -1].abs().sum() > 0


def test_imagination_without_gradients_matches_the_dense_rollout():
    from sensei.agent.actor_critic import Actor
    from sensei.agent.world_model import WorldModel
    from sensei.config import AgentConfig

    cfg = AgentConfig(size="debug", stoch=STOCH, classes=CLASSES, horizon=4)
    cfg.deter, cfg.units, cfg.layers, cfg.cnn_depth = 16, 12, 1, 4
    torch.manual_seed(0)
    wm = WorldModel(3, cfg, {"reward": True})
    actor = Actor(wm.feat_dim, 3, True, cfg)
    start_index = torch.randint(CLASSES, (6, STOCH))
    start = {"deter": torch.randn(6, 16), "stoch": LatentFeat(torch.zeros(6, 0), start_index, CLASSES).dense(),
             "cont": torch.ones(6)}
    with torch.no_grad():
        torch.manual_seed(1)
        traj = wm.imagine(actor, start, backprop=False)
        torch.manual_seed(1)
        deter, stoch = start["deter"], start["stoch"]
        for t in range(cfg.horizon):
            action, _ = actor.sample(wm.feat(deter, stoch))
            deter = wm.rssm.dynamics(deter, stoch, action)
            stoch = wm.rssm.sample(wm.rssm.prior(deter))
            assert torch.equal(traj["action"][t], action)
            assert torch.allclose(traj["feat"].deter[t + 1], deter, atol=1e-5)
            assert torch.equal(traj["feat"].index[t + 1], stoch.unflatten(-1, (STOCH, CLASSES)).argmax(-1))
