"""Plan2Explore ensemble: N next-latent predictors with stacked weights, evaluated as batched matmuls."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sensei.agent.nets import layer_norm_stacked


def _uniform(shape: tuple[int, ...], fan_in: int) -> nn.Parameter:
    bound = 1.0 / math.sqrt(fan_in)
    return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))


class Ensemble(nn.Module):
    """``size`` MLPs g_theta^n(h_t, z_t, a_t) -> z_{t+1} (paper eq. "Ensemble predictor").

    Each member is ``layers`` x (Linear -> LayerNorm -> SiLU) + a linear output, all members'
    weights stacked on a leading axis so one ``bmm`` evaluates the whole ensemble. The input is
    split into its dense part cat(h_t, a_t) and the one-hot z_t given as class indices: the
    first layer's z_t product is then a sum of ``stoch`` weight rows (``embedding_bag``) instead
    of a (N, stoch*classes) matmul, the largest cost of the ensemble. The target is the next
    posterior's flattened one-hot sample z_{t+1} (:func:`transition_pairs`), as in DreamerV3's
    Plan2Explore (``disag_target: [stoch]``). ``measure`` is how members' predictions disagree:
    ``std`` (the authors' code) or ``variance`` (the paper's equation).
    """

    def __init__(self, size: int, dense_dim: int, stoch: int, classes: int, units: int, layers: int,
                 measure: str = "std"):
        super().__init__()
        if layers < 1:
            raise ValueError("the ensemble needs at least one hidden layer (agent.ensemble_layers >= 1)")
        if measure not in ("std", "variance"):
            raise ValueError(f"measure must be 'std' or 'variance', got {measure!r}")
        self.size, self.stoch, self.classes, self.units, self.measure = size, stoch, classes, units, measure
        fan_in = dense_dim + stoch * classes
        # First layer of all members side by side: (in, E * units), member e in columns e*units:(e+1)*units.
        self.dense_weight = _uniform((dense_dim, size * units), fan_in)
        self.stoch_weight = _uniform((stoch * classes, size * units), fan_in)
        self.weights = nn.ParameterList(_uniform((size, units, units), units) for _ in range(layers - 1))
        self.norm_weights = nn.ParameterList(nn.Parameter(torch.ones(size, 1, units)) for _ in range(layers))
        self.norm_biases = nn.ParameterList(nn.Parameter(torch.zeros(size, 1, units)) for _ in range(layers))
        self.out_weight = _uniform((size, units, stoch * classes), units)
        self.out_bias = nn.Parameter(torch.zeros(size, 1, stoch * classes))
        self.register_buffer("class_offsets", torch.arange(stoch) * classes, persistent=False)

    def matmul_parameters(self) -> list[nn.Parameter]:
        """The parameters only matrix products read (what bf16 autocast casts): not the embedding or norms."""
        return [self.dense_weight, *self.weights, self.out_weight, self.out_bias]

    def stoch_index(self, stoch: Tensor) -> Tensor:
        """Flattened one-hot z (..., stoch*classes) -> class indices (..., stoch)."""
        return stoch.unflatten(-1, (self.stoch, self.classes)).argmax(-1)

    def hidden(self, dense: Tensor, stoch_index: Tensor) -> Tensor:
        """The last hidden layer of every member (E, N, units)."""
        hidden = dense @ self.dense_weight  # (N, E*units)
        hidden = hidden + F.embedding_bag(stoch_index + self.class_offsets, self.stoch_weight, mode="sum")
        hidden = hidden.view(dense.shape[0], self.size, self.units).transpose(0, 1)  # (E, N, units)
        hidden = F.silu(layer_norm_stacked(hidden, self.norm_weights[0], self.norm_biases[0]))
        for weight, norm_w, norm_b in zip(self.weights, self.norm_weights[1:], self.norm_biases[1:]):
            hidden = F.silu(layer_norm_stacked(torch.bmm(hidden, weight), norm_w, norm_b))
        return hidden

    def forward(self, dense: Tensor, stoch_index: Tensor) -> Tensor:
        """dense (N, D) = cat(h, a), stoch_index (N, stoch) -> (E, N, stoch*classes) predictions of every member."""
        return torch.baddbmm(self.out_bias, self.hidden(dense, stoch_index), self.out_weight)

    def loss(self, dense: Tensor, stoch_index: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
        """Mean squared error of every member against ``target`` (N, out), summed over members."""
        sq_err = (self(dense, stoch_index) - target.unsqueeze(0)).pow(2).mean(-1)  # (E, N)
        if mask is None:
            return sq_err.mean(-1).sum()
        mask = mask.to(sq_err.dtype)
        return ((sq_err * mask).sum(-1) / mask.sum().clamp(min=1.0)).sum()

    def disagreement(self, dense: Tensor, stoch_index: Tensor, chunk: int = 512) -> Tensor:
        """r_dis of (N, D), (N, stoch) inputs -> (N,), over the J = stoch*classes output dims.

        ``variance``: (1/J) sum_j Var_n(z_hat^n_j), the paper's eq. for r^dis; ``std``:
        (1/J) sum_j Std_n(z_hat^n_j), the authors' code (both population statistics over the
        members). Evaluated ``chunk`` rows at a time so the (E, chunk, J) predictions stay in
        cache, centred in place (several times faster on CPU than ``Tensor.var(0)``).
        """
        centred_bias = (self.out_bias - self.out_bias.mean(0)).float()  # (E, 1, J)
        out = []
        for dense_part, index_part in zip(dense.split(chunk), stoch_index.split(chunk)):
            preds = torch.bmm(self.hidden(dense_part, index_part), self.out_weight).float()  # (E, n, J)
            centred = preds.sub_(preds.mean(0)).add_(centred_bias)
            if self.measure == "variance":
                out.append(torch.linalg.vector_norm(centred, dim=(0, 2)).square() / (self.size * centred.shape[-1]))
            else:
                variance = centred.square().mean(0)  # (n, J)
                out.append(variance.sqrt().mean(-1))
        return torch.cat(out)


def transition_pairs(deter: Tensor, stoch: Tensor, action: Tensor, is_first: Tensor) -> dict[str, Tensor]:
    """The ensemble's training rows of a (B, T) posterior sequence: (h_t, z_t, a_t) -> z_{t+1}.

    ``action[:, t]`` is the action taken *before* observation t, so a_t is ``action[:, t+1]``;
    a row is invalid where step t+1 starts an episode (z_{t+1} does not follow from step t).
    Returns ``dense`` cat(h_t, a_t) (B*(T-1), deter+A), ``stoch`` z_t (B*(T-1), S*K), ``target``
    z_{t+1} (B*(T-1), S*K) and ``valid`` (B*(T-1),) bool.
    """
    return {"dense": torch.cat([deter[:, :-1], action[:, 1:]], -1).flatten(0, 1),
            "stoch": stoch[:, :-1].flatten(0, 1), "target": stoch[:, 1:].flatten(0, 1),
            "valid": ~is_first[:, 1:].flatten()}
