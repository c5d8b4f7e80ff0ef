"""DreamerV3's optimiser: Adam over one group of parameters with global-norm gradient clipping."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor, nn


class Optimizer:
    """Adam + ``clip_grad_norm_(clip)``; :meth:`step` is one backward pass and one update."""

    def __init__(self, params: Iterable[nn.Parameter], lr: float, eps: float, clip: float):
        self.params = [p for p in params if p.requires_grad]
        self.clip = clip
        self.adam = torch.optim.Adam(self.params, lr=lr, eps=eps)

    def step(self, loss: Tensor) -> Tensor:
        """Backpropagate ``loss`` into fresh gradients, clip them, update; returns the pre-clip grad norm."""
        self.adam.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.params, self.clip)
        self.adam.step()
        return grad_norm

    def state_dict(self) -> dict:
        """Adam's moments and step counts."""
        return self.adam.state_dict()

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict`."""
        self.adam.load_state_dict(state)
