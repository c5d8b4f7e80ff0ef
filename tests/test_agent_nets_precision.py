"""The bf16 fast paths of the agent's building blocks compute what the fp32 ones do."""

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
