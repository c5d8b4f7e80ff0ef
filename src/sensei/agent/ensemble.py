"""Plan2Explore ensemble: N next-latent predictors with stacked weights, evaluated as batched matmuls."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from sensei.agent.nets import layer_norm_stacked


def _uniform(shape: tuple[int, ...], fan_in: int) -> nn.Parameter:
    bound = 1.0 / math.sqrt(fan_in)
    return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))


class Ensemble(nn.Module):
    """``size`` MLPs g_theta^n(h_t, z_t, a_t) -> z_{t+1} (paper eq. "Ensemble predictor").

    Each member is ``layers`` x (Linear -> LayerNorm -> SiLU) + a linear output, all members'
    weights stacked on a leading axis so one ``baddbmm`` evaluates the whole ensemble. The
    target is the next posterior's flattened stoch x classes probabilities (softer than the
    one-hot sample, so the members' variance measures disagreement rather than sampling noise).
    """

    def __init__(self, size: int, inp: int, out: int, units: int, layers: int):
        super().__init__()
        self.size = size
        dims = [inp] + [units] * layers
        self.weights = nn.ParameterList(_uniform((size, d_in, d_out), d_in) for d_in, d_out in zip(dims, dims[1:]))
        self.norm_weights = nn.ParameterList(nn.Parameter(torch.ones(size, 1, units)) for _ in range(layers))
        self.norm_biases = nn.ParameterList(nn.Parameter(torch.zeros(size, 1, units)) for _ in range(layers))
        self.out_weight = _uniform((size, dims[-1], out), dims[-1])
        self.out_bias = nn.Parameter(torch.zeros(size, 1, out))

    def forward(self, x: Tensor) -> Tensor:
        """(N, inp) -> (E, N, out) predictions of every member."""
        first = self.weights[0]  # (E, inp, units)
        # The input is shared by all members: one (N, inp) @ (inp, E*units) GEMM instead of E.
        hidden = (x @ first.permute(1, 0, 2).reshape(first.shape[1], -1)).view(x.shape[0], self.size, -1)
        hidden = hidden.transpose(0, 1)  # (E, N, units)
        hidden = nn.functional.silu(layer_norm_stacked(hidden, self.norm_weights[0], self.norm_biases[0]))
        for weight, norm_w, norm_b in zip(self.weights[1:], self.norm_weights[1:], self.norm_biases[1:]):
            hidden = nn.functional.silu(layer_norm_stacked(torch.bmm(hidden, weight), norm_w, norm_b))
        return torch.baddbmm(self.out_bias, hidden, self.out_weight)  # (E, N, out)

    def loss(self, x: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        """Mean squared error of every member against ``target`` (N, out), summed over members."""
        sq_err = (self(x) - target.unsqueeze(0)).pow(2).mean(-1)  # (E, N)
        if mask is None:
            return sq_err.mean(-1).sum()
        mask = mask.to(sq_err.dtype)
        return ((sq_err * mask).sum(-1) / mask.sum().clamp(min=1.0)).sum()

    def disagreement(self, x: Tensor, chunk: int = 2048) -> Tensor:
        """r_dis = (1/J) sum_j Var_n(z_hat^n_j) (paper eq. for r^dis): (N, inp) -> (N,).

        Evaluated ``chunk`` rows at a time so the (E, chunk, out) predictions stay in cache.
        """
        return torch.cat([self(part).float().var(0, unbiased=False).mean(-1) for part in x.split(chunk)])
