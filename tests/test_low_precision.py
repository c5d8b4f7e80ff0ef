"""bf16 without per-call casts: one bf16 copy per frozen weight per update, cached z blocks; same numbers."""

import contextlib

import torch

import sensei.agent.agent as agent_module
from sensei.agent.agent import low_precision_weights
from sensei.agent.nets import MLP, LatentFeat
from test_agent_agent import make_agent, make_batch


def _casts_and_metrics(monkeypatch, swap: bool) -> tuple[int, dict, dict]:
    if not swap:
        monkeypatch.setattr(agent_module, "low_precision_weights", lambda *a, **k: contextlib.nullcontext())
    agent = make_agent("sensei", None, "agent.precision=bf16")
    batch = make_batch()
    torch.manual_seed(3)
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        metrics = agent.train_step(batch)
    casts = sum(e.count for e in prof.key_averages() if e.key == "aten::_to_copy")
    monkeypatch.undo()
    return casts, metrics, {k: v.detach().clone() for k, v in agent.expl_ac.state_dict().items()}


def test_bf16_weights_cast_once_give_the_same_update_with_fewer_casts(monkeypatch):
    casts_swap, metrics_swap, actor_swap = _casts_and_metrics(monkeypatch, swap=True)
    casts_plain, metrics_plain, actor_plain = _casts_and_metrics(monkeypatch, swap=False)
    assert metrics_swap.keys() == metrics_plain.keys()
    # The same bf16 values go into the same ops; a strided bf16 weight view may take another kernel
    # (another summation order): measured differences 1e-4 relative at most, far below bf16's 4e-3.
    for key in metrics_plain:
        assert abs(metrics_swap[key] - metrics_plain[key]) <= 1e-3 * (1e-3 + abs(metrics_plain[key])), key
    for key in actor_plain:
        assert torch.allclose(actor_swap[key], actor_plain[key], rtol=1e-3, atol=1e-6), key
    assert casts_swap < casts_plain  # horizon 3 here; 15 at every real size saves more


def test_the_fp32_masters_come_back_and_fp32_runs_are_left_alone():
    net = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.LayerNorm(3))
    net.requires_grad_(False)
    masters = [(p.data_ptr(), p.detach().clone()) for p in net.parameters()]
    with low_precision_weights(torch.bfloat16, net):
        assert net[0].weight.dtype == net[0].bias.dtype == torch.bfloat16
        assert net[1].weight.dtype == torch.float32  # norms run in fp32 under autocast: not swapped
    for p, (ptr, value) in zip(net.parameters(), masters):  # the very fp32 tensors, unchanged
        assert p.dtype == torch.float32 and p.data_ptr() == ptr and torch.equal(p, value)
    with low_precision_weights(None, net):
        assert net[0].weight.dtype == torch.float32
    trainable = torch.nn.Linear(4, 3)  # a weight that gets gradients keeps autocast's own (cached) cast
    with low_precision_weights(torch.bfloat16, trainable):
        assert trainable.weight.dtype == torch.float32


def test_the_z_block_is_kept_until_the_weight_changes():
    torch.manual_seed(0)
    mlp = MLP(5 + 4 * 6, 8, 1, 2)
    latent = LatentFeat(torch.randn(3, 5), torch.randint(6, (3, 4)), 6)
    with torch.no_grad():
        first = mlp(latent)
        block = mlp._z_cache[1]
        second = mlp(latent)
        assert mlp._z_cache[1] is block and torch.equal(first, second)
        mlp.hidden[0].weight.add_(1.0)  # an optimiser step moves the version counter
        third = mlp(latent)
    assert mlp._z_cache[1] is not block
    assert torch.allclose(third, mlp(latent.dense()).detach(), atol=1e-5)


def test_the_z_block_is_contiguous_in_every_dtype():
    """embedding_bag gathers rows of the block: a strided (transposed-view) block made it 25-50x slower
    in fp32, where ``Tensor.to`` of the same dtype had kept the view."""
    from sensei.agent.nets import z_block

    weight = torch.randn(8, 5 + 4 * 6, requires_grad=True)
    for dtype in (torch.float32, torch.bfloat16):
        block = z_block(weight, 5, 24, dtype)
        assert block.shape == (24, 8) and block.is_contiguous() and block.dtype == dtype
        assert torch.equal(block.float(), weight.detach()[:, 5:].t().to(dtype).float())
        assert block.requires_grad  # the gradient path (critics on imagined states) still reaches the weight
