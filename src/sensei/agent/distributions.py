"""The output distributions of DreamerV3: symlog, twohot over symlog bins, categoricals with unimix.

Everything here is a plain function (or a buffer-holding module) on tensors, so the world
model, the critics and the tests share one implementation.
"""

from __future__ import annotations

import torch
from torch import Tensor


def symlog(x: Tensor) -> Tensor:
    """sign(x) * log(1 + |x|), DreamerV3's squashing for targets of unknown scale."""
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: Tensor) -> Tensor:
    """The inverse of :func:`symlog`: sign(x) * (exp(|x|) - 1)."""
    return torch.sign(x) * torch.expm1(x.abs())


class TwoHot(torch.nn.Module):
    """Twohot codes over ``bins`` values spaced evenly in symlog space on [low, high]."""

    def __init__(self, bins: int = 255, low: float = -20.0, high: float = 20.0):
        super().__init__()
        self.register_buffer("bins", torch.linspace(low, high, bins), persistent=False)

    def _neighbours(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Index of the bin below symlog(x) (clipped into the bins' range) and the weight of the one above."""
        bins = self.bins
        y = symlog(x.float()).clamp(bins[0], bins[-1])
        below = (torch.searchsorted(bins, y.contiguous(), right=True) - 1).clamp(0, len(bins) - 2)
        weight_above = ((y - bins[below]) / (bins[below + 1] - bins[below])).clamp(0.0, 1.0)
        return below, weight_above

    def encode(self, x: Tensor) -> Tensor:
        """(...,) real values -> (..., bins) weights on the two bins around symlog(x), clipped to the ends."""
        below, weight_above = self._neighbours(x)
        target = torch.zeros(*below.shape, len(self.bins), device=below.device)
        target.scatter_(-1, below.unsqueeze(-1), (1.0 - weight_above).unsqueeze(-1))
        target.scatter_add_(-1, below.unsqueeze(-1) + 1, weight_above.unsqueeze(-1))
        return target

    def decode(self, logits: Tensor) -> Tensor:
        """(..., bins) logits -> (...,) the symexp of the expected bin value (in fp32)."""
        return symexp(torch.matmul(torch.softmax(logits.float(), -1), self.bins))

    def nll(self, log_probs: Tensor, x: Tensor) -> Tensor:
        """(..., bins) log-probabilities, (...,) targets -> (...,) cross-entropy against the twohot code of x."""
        below, weight_above = self._neighbours(x)
        pair = torch.stack([below, below + 1], -1)  # (..., 2): the code is zero everywhere else
        log_p = log_probs.gather(-1, pair)
        return -((1.0 - weight_above) * log_p[..., 0] + weight_above * log_p[..., 1])

    def loss(self, logits: Tensor, x: Tensor) -> Tensor:
        """(..., bins) logits, (...,) targets -> (...,) cross-entropy against the twohot code of x."""
        return self.nll(torch.log_softmax(logits.float(), -1), x)


def unimix_probs(logits: Tensor, unimix: float) -> Tensor:
    """Probabilities of a categorical mixed with ``unimix`` of the uniform (DreamerV3's 1%)."""
    probs = torch.softmax(logits.float(), -1)
    if unimix > 0.0:
        probs = (1.0 - unimix) * probs + unimix / probs.shape[-1]
    return probs


def unimix_logits(logits: Tensor, unimix: float) -> Tensor:
    """Log-probabilities of :func:`unimix_probs`."""
    return torch.log(unimix_probs(logits, unimix))


def onehot(index: Tensor, classes: int, dtype: torch.dtype) -> Tensor:
    """(...,) class indices -> (..., classes) one-hot in ``dtype`` (a scatter: no int64 intermediate)."""
    out = torch.zeros(*index.shape, classes, dtype=dtype, device=index.device)
    return out.scatter_(-1, index.unsqueeze(-1), 1.0)


def sample_index(probs: Tensor) -> Tensor:
    """The class index (...,) of a sample of the categorical ``probs`` over the last axis (no gradient)."""
    # Inverse-CDF sampling: one uniform per categorical, no logs (cheaper than Gumbel-max on CPU).
    uniform = torch.rand(*probs.shape[:-1], 1, device=probs.device, dtype=probs.dtype)
    return (probs.detach().cumsum(-1) < uniform).sum(-1).clamp_(max=probs.shape[-1] - 1)


def sample_onehot(probs: Tensor) -> Tensor:
    """A one-hot sample of the categorical ``probs`` over the last axis, with straight-through gradients.

    The same sample as ``onehot(sample_index(probs))`` for the same random state.
    """
    sample = onehot(sample_index(probs), probs.shape[-1], probs.dtype)
    if not probs.requires_grad:  # probs - probs.detach() is exactly 0: skip the two passes
        return sample
    return sample + (probs - probs.detach())


def mode_onehot(log_probs: Tensor) -> Tensor:
    """The most likely class as a one-hot vector (no gradient)."""
    return onehot(log_probs.detach().argmax(-1), log_probs.shape[-1], log_probs.dtype)


def categorical_entropy(log_probs: Tensor) -> Tensor:
    """Entropy over the last axis."""
    return -(log_probs.exp() * log_probs).sum(-1)


def categorical_kl(log_p: Tensor, log_q: Tensor) -> Tensor:
    """KL(p || q) of factorised categoricals (..., stoch, classes) -> (...,), summed over latents."""
    return (log_p.exp() * (log_p - log_q)).sum((-2, -1))


def bounded_normal(raw: Tensor, min_std: float = 0.1, max_std: float = 1.0) -> torch.distributions.Normal:
    """DreamerV3's continuous actor head: tanh mean in [-1, 1] and std in [min_std, max_std]."""
    mean, std = raw.float().chunk(2, -1)
    return torch.distributions.Normal(torch.tanh(mean), (max_std - min_std) * torch.sigmoid(std + 2.0) + min_std)
