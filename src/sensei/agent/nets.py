"""Building blocks of DreamerV3 (2023): LayerNorm + SiLU MLPs, the LayerNorm GRU cell, CNN en/decoder, and
the symbolic cells' one-hot encoder and categorical decoder."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sensei.agent.distributions import onehot


def compute_dtype(x: Tensor) -> torch.dtype:
    """The dtype a matmul on float ``x`` runs in here: autocast's (bf16) inside an enabled autocast region."""
    if torch.is_autocast_enabled(x.device.type):
        return torch.get_autocast_dtype(x.device.type)
    return x.dtype if x.is_floating_point() else torch.float32


class LatentFeat:
    """The features cat(h, z) with the one-hot z kept as class indices.

    Imagination without gradients passes these instead of the dense (..., deter + stoch*classes)
    features: an :class:`MLP`'s first layer then sums ``stoch`` weight rows (``embedding_bag``)
    instead of multiplying by a mostly-zero matrix, about 5x cheaper at 32x32 latents in fp32.
    Where the first layer needs a gradient under bf16 autocast (critics trained on imagined
    states), the one-hot matmul on the matrix units is faster than embedding_bag's backward
    (a scatter-add), and the layer runs dense.
    """

    __slots__ = ("deter", "index", "classes")

    def __init__(self, deter: Tensor, index: Tensor, classes: int):
        self.deter, self.index, self.classes = deter, index, classes  # (..., deter), (..., stoch) long

    @classmethod
    def from_dense(cls, deter: Tensor, stoch: Tensor, classes: int) -> LatentFeat:
        """From h and the flattened, exactly one-hot z (..., stoch*classes), e.g. a straight-through sample."""
        # The class index of a one-hot row is its dot product with 0..classes-1: one matvec, ~8x faster than argmax.
        values = torch.arange(classes, dtype=torch.float32, device=stoch.device)
        index = torch.matmul(stoch.detach().unflatten(-1, (-1, classes)).float(), values)
        return cls(deter, index.round_().long(), classes)

    def __getitem__(self, item) -> LatentFeat:
        return LatentFeat(self.deter[item], self.index[item], self.classes)

    @property
    def shape(self) -> torch.Size:
        return self.deter.shape

    def detach(self) -> LatentFeat:
        return LatentFeat(self.deter.detach(), self.index, self.classes)

    def dense(self, dtype: torch.dtype | None = None) -> Tensor:
        """The equivalent dense features cat(h, one_hot(z)), in ``dtype`` (default h's)."""
        dtype = dtype or self.deter.dtype
        return torch.cat([self.deter.to(dtype), onehot(self.index, self.classes, dtype).flatten(-2)], -1)


def z_block(weight: Tensor, start: int, size: int, dtype: torch.dtype) -> Tensor:
    """Columns ``start:start + size`` of ``weight`` transposed to (size, units), contiguous, in ``dtype``.

    ``Tensor.to`` of an unchanged dtype returns the strided transposed view even when asked for
    contiguous memory, and ``embedding_bag`` gathering rows of that view is 25-50x slower (measured
    in fp32, 15360 bags: 275 vs 5-10 ms); so the same dtype is copied by ``contiguous``, another
    cast straight into contiguous memory (one copy either way)."""
    block = weight[:, start:start + size].t()
    return block.contiguous() if block.dtype == dtype else block.to(dtype, memory_format=torch.contiguous_format)


class MLP(nn.Module):
    """``layers`` x (Linear -> LayerNorm -> SiLU), then an optional linear output layer."""

    def __init__(self, inp: int, units: int, layers: int, out: int | None = None, zero_out: bool = False):
        super().__init__()
        blocks: list[nn.Module] = []
        for i in range(layers):
            blocks += [nn.Linear(inp if i == 0 else units, units, bias=False), nn.LayerNorm(units), nn.SiLU()]
        self.hidden = nn.Sequential(*blocks)
        self.out = nn.Linear(units if layers else inp, out) if out is not None else None
        if self.out is not None and zero_out:
            # Reward and value heads start at exactly 0 so early targets do not explode (DreamerV3).
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def forward(self, x: Tensor | LatentFeat) -> Tensor:
        if isinstance(x, LatentFeat):
            return self.from_first_layer(self._latent_first_layer(x))
        x = self.hidden(x)
        return self.out(x) if self.out is not None else x

    def first_layer_part(self, x: Tensor, start: int) -> Tensor:
        """``x``'s share of the first layer's output, x @ W[:, start:start + D].T for x (..., D).

        The first layer has no bias, so the shares of the blocks of cat(a, b, ...) add up to its
        output: a block known for a whole sequence is projected in one large matmul, outside a loop.
        """
        return F.linear(x, self.hidden[0].weight[:, start:start + x.shape[-1]])

    def from_first_layer(self, pre: Tensor) -> Tensor:
        """The rest of the MLP, from the first linear layer's output ``pre``."""
        x = self.hidden[1:](pre)
        return self.out(x) if self.out is not None else x

    def onehot_part(self, index: Tensor, classes: int, start: int) -> Tensor:
        """The first layer's share of a block of one-hot latents given as class indices (..., stoch).

        Equal to ``first_layer_part(one_hot(index).flatten(-2), start)``, computed as a sum of
        ``stoch`` weight rows (``embedding_bag``) in the compute dtype.
        """
        weight, stoch = self.hidden[0].weight, index.shape[-1]
        offsets = torch.arange(stoch, device=index.device) * classes
        rows = (index + offsets).reshape(-1, stoch)  # rows of the z block of the weight
        z_weight = self._z_weight(weight, start, stoch * classes, compute_dtype(weight))
        return F.embedding_bag(rows, z_weight, mode="sum").view(*index.shape[:-1], -1)

    def _z_weight(self, weight: Tensor, start: int, size: int, dtype: torch.dtype) -> Tensor:
        """The z block of the first layer's weight as (size, units), contiguous (strided gathers are
        slow), in ``dtype``.

        Without a gradient to the weight the block is kept until the weight changes (its version
        counter moves at every optimiser step), so the 15 imagination steps of an update transpose
        and cast it once instead of at every step.
        """
        if (torch.is_grad_enabled() and weight.requires_grad) or torch.compiler.is_compiling():
            return z_block(weight, start, size, dtype)  # (compiled: the graph fuses the copy)
        key = (weight.data_ptr(), weight._version, start, size, dtype)
        cached = getattr(self, "_z_cache", None)
        if cached is None or cached[0] != key:
            cached = (key, z_block(weight.detach(), start, size, dtype))
            self._z_cache = cached
        return cached[1]

    def _latent_first_layer(self, feat: LatentFeat) -> Tensor:
        if not len(self.hidden):
            raise ValueError("LatentFeat inputs need an MLP with at least one hidden layer")
        first = self.hidden[0]
        dtype = compute_dtype(feat.deter)
        if dtype != torch.float32 and torch.is_grad_enabled() and first.weight.requires_grad:
            return first(feat.dense(dtype))  # see LatentFeat: the matrix units beat embedding_bag's backward
        deter_dim = feat.deter.shape[-1]
        deter_part = self.first_layer_part(feat.deter, 0)
        return deter_part + self.onehot_part(feat.index, feat.classes, deter_dim).to(deter_part.dtype)


class LayerNormGRUCell(nn.Module):
    """DreamerV3's GRU: one fused linear, LayerNorm on the gates, update gate biased towards keeping h."""

    def __init__(self, inp: int, size: int):
        super().__init__()
        self.linear = nn.Linear(inp + size, 3 * size, bias=False)
        self.norm = nn.LayerNorm(3 * size)

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        reset, cand, update = self.norm(self.linear(torch.cat([x, h], -1))).chunk(3, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * h


class ChannelNorm(nn.LayerNorm):
    """LayerNorm over the channels of an NCHW tensor (free of copies when it is channels_last)."""

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


def _stage_channels(depth: int, stages: int) -> list[int]:
    return [depth * 2**i for i in range(stages)]


class ConvEncoder(nn.Module):
    """64x64x3 uint8 -> flat features: 4 stride-2 convs (k4) with channels depth, 2*depth, 4*depth, 8*depth."""

    stages = 4

    def __init__(self, depth: int, channels_last: bool = True):
        super().__init__()
        self.channels_last = channels_last
        layers: list[nn.Module] = []
        inp = 3
        for ch in _stage_channels(depth, self.stages):
            layers += [nn.Conv2d(inp, ch, 4, 2, 1, bias=False), ChannelNorm(ch), nn.SiLU()]
            inp = ch
        self.net = nn.Sequential(*layers)
        self.out_dim = inp * 4 * 4

    def forward(self, image: Tensor) -> Tensor:
        # image: (N, 64, 64, 3) uint8; permuting NHWC gives channels_last NCHW without a copy.
        x = image.permute(0, 3, 1, 2)
        dtype = compute_dtype(x)
        if dtype == torch.float32:
            x = x.float() / 255.0 - 0.5
        else:  # straight to the conv's dtype: x - 127.5 is exact in bf16, one rounding in the division
            x = x.to(dtype).sub_(127.5).div_(255.0)
        if not self.channels_last:
            x = x.contiguous()
        return self.net(x).flatten(1)  # (N, 8*depth*4*4)


class ConvDecoder(nn.Module):
    """Features -> 64x64x3 image in [-0.5, 0.5] (the encoder mirrored with transposed convs)."""

    def __init__(self, inp: int, depth: int, channels_last: bool = True):
        super().__init__()
        self.channels_last = channels_last
        chans = _stage_channels(depth, ConvEncoder.stages)[::-1]  # 8d, 4d, 2d, d
        self.start_channels = chans[0]
        self.linear = nn.Linear(inp, chans[0] * 4 * 4)
        layers: list[nn.Module] = []
        for ch_in, ch_out in zip(chans, chans[1:]):
            layers += [nn.ConvTranspose2d(ch_in, ch_out, 4, 2, 1, bias=False), ChannelNorm(ch_out), nn.SiLU()]
        layers.append(nn.ConvTranspose2d(chans[-1], 3, 4, 2, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, feat: Tensor) -> Tensor:
        x = self.linear(feat).view(-1, self.start_channels, 4, 4)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.net(x).permute(0, 2, 3, 1)  # (N, 64, 64, 3)


class CellEncoder(nn.Module):
    """Symbolic cells ``(N, rows, cols)`` of ``vocab`` ids -> features: every cell one-hot, then an MLP.

    The first layer of the one-hot input is a sum of ``cells`` weight rows (``embedding_bag``), the
    same product as a dense matmul on the ``cells * vocab`` one-hot vector without building it.
    """

    def __init__(self, cells: int, vocab: int, units: int, layers: int):
        super().__init__()
        self.cells, self.vocab = cells, vocab
        self.mlp = MLP(cells * vocab, units, max(layers, 1))
        self.out_dim = units

    def forward(self, cells: Tensor) -> Tensor:
        index = cells.reshape(cells.shape[0], self.cells).long()
        return self.mlp.from_first_layer(self.mlp.onehot_part(index, self.vocab, 0))


class CellDecoder(nn.Module):
    """Features -> logits ``(N, cells, vocab)``: a categorical over the vocabulary for every cell."""

    def __init__(self, inp: int, cells: int, vocab: int, units: int, layers: int):
        super().__init__()
        self.cells, self.vocab = cells, vocab
        self.mlp = MLP(inp, units, layers, cells * vocab)

    def forward(self, feat: Tensor) -> Tensor:
        return self.mlp(feat).unflatten(-1, (self.cells, self.vocab))


class CellConvEncoder(nn.Module):
    """Symbolic cells ``(N, rows, cols)`` -> flat features: the crop as ``vocab`` one-hot channels, then two
    3x3 convolutions (``depth`` channels, padding 1, ChannelNorm, SiLU), flattened.

    Unlike :class:`CellEncoder`'s weight rows per (cell, id), a filter is shared by every cell: an object
    learnt where it stood in one crop is read wherever it stands in a new one (measured on KeyChest:
    benchmarks/README.md "Does the world model see the key at all?").
    """

    def __init__(self, rows: int, cols: int, vocab: int, depth: int):
        super().__init__()
        self.shape, self.vocab = (rows, cols), vocab
        self.net = nn.Sequential(nn.Conv2d(vocab, depth, 3, 1, 1, bias=False), ChannelNorm(depth), nn.SiLU(),
                                 nn.Conv2d(depth, depth, 3, 1, 1, bias=False), ChannelNorm(depth), nn.SiLU())
        self.out_dim = depth * rows * cols

    def forward(self, cells: Tensor) -> Tensor:
        onehot = F.one_hot(cells.reshape(-1, *self.shape).long(), self.vocab).permute(0, 3, 1, 2)
        return self.net(onehot.to(compute_dtype(self.net[0].weight))).flatten(1)


class CellConvDecoder(nn.Module):
    """Features -> logits ``(N, cells, vocab)``: a linear layer to ``depth`` channels per cell, a 3x3
    convolution (ChannelNorm, SiLU) and a 1x1 convolution to the ``vocab`` logits, shared by every cell."""

    def __init__(self, inp: int, rows: int, cols: int, vocab: int, depth: int):
        super().__init__()
        self.shape, self.vocab, self.depth = (rows, cols), vocab, depth
        self.linear = nn.Linear(inp, depth * rows * cols)
        self.net = nn.Sequential(ChannelNorm(depth), nn.SiLU(), nn.Conv2d(depth, depth, 3, 1, 1, bias=False),
                                 ChannelNorm(depth), nn.SiLU(), nn.Conv2d(depth, vocab, 1))

    def forward(self, feat: Tensor) -> Tensor:
        x = self.net(self.linear(feat).view(-1, self.depth, *self.shape))  # (N, vocab, rows, cols)
        return x.flatten(2).transpose(1, 2)  # (N, rows * cols, vocab)


def lerp_params_(target: nn.Module, source: nn.Module, fraction: float) -> None:
    """target <- (1 - fraction) * target + fraction * source, for the slow critic (EMA)."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), fraction)


def layer_norm_stacked(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """LayerNorm over the last axis with per-member affine parameters of shape (E, 1, units)."""
    return torch.addcmul(bias, F.layer_norm(x, x.shape[-1:]), weight)
