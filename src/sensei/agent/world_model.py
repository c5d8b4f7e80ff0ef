"""The DreamerV3 world model: RSSM with 32x32 categorical latents, decoders and named scalar heads.

Conventions: ``deter`` is h_t (deter,), ``stoch`` is the flattened one-hot z_t (stoch*classes,),
``feat = cat(deter, stoch)``. Actions enter normalised: one-hot for discrete, [-1, 1] for
continuous. Images are reconstructed in [-0.5, 0.5] (uint8 / 255 - 0.5) with an MSE summed
over pixels; symbolic ``cells`` (``env.obs=symbolic``: ids of a small vocabulary) replace the image,
encoded one-hot and decoded as one categorical per cell (cross-entropy summed over cells); a binary
``vector`` (every bound in [0, 1]) is decoded as Bernoulli logits with
BCE, any other vector with MSE in symlog space.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sensei.agent.distributions import TwoHot, categorical_kl, sample_index, sample_onehot, symlog, unimix_probs
from sensei.agent.nets import (
    MLP,
    CellConvDecoder,
    CellConvEncoder,
    CellDecoder,
    CellEncoder,
    ConvDecoder,
    ConvEncoder,
    LatentFeat,
    LayerNormGRUCell,
)
from sensei.config import AgentConfig


def kl_balanced_loss(post_logp: Tensor, prior_logp: Tensor, free_nats: float, dyn_scale: float,
                     rep_scale: float) -> tuple[Tensor, Tensor, Tensor]:
    """DreamerV3's KL balancing with free nats (its eq. "L_dyn" / "L_rep").

    dyn = max(free, KL(sg(post) || prior)) trains the prior, rep = max(free, KL(post || sg(prior)))
    the posterior; below ``free_nats`` each term is a constant without gradient.
    Inputs (..., stoch, classes) log-probs -> (loss, dyn_kl, rep_kl), each (...,).
    """
    dyn_kl = categorical_kl(post_logp.detach(), prior_logp)
    rep_kl = categorical_kl(post_logp, prior_logp.detach())
    loss = dyn_scale * dyn_kl.clamp(min=free_nats) + rep_scale * rep_kl.clamp(min=free_nats)
    return loss, dyn_kl, rep_kl


class RSSM(nn.Module):
    """h_{t+1} = f(h_t, z_t, a_t); prior p(z | h); posterior q(z | h, embed) (paper eqs. 1-3)."""

    def __init__(self, embed_dim: int, action_dim: int, cfg: AgentConfig):
        super().__init__()
        self.deter, self.stoch, self.classes, self.unimix = cfg.deter, cfg.stoch, cfg.classes, cfg.unimix
        latent = cfg.stoch * cfg.classes
        self.img_in = MLP(latent + action_dim, cfg.units, 1)
        self.gru = LayerNormGRUCell(cfg.units, cfg.deter)
        self.prior_net = MLP(cfg.deter, cfg.units, 1, latent)
        self.post_net = MLP(cfg.deter + embed_dim, cfg.units, 1, latent)

    def initial(self, batch: int, device: torch.device) -> tuple[Tensor, Tensor]:
        """Zero (deter, stoch) for ``batch`` sequences."""
        return (torch.zeros(batch, self.deter, device=device),
                torch.zeros(batch, self.stoch * self.classes, device=device))

    def _probs(self, logits: Tensor) -> Tensor:
        return unimix_probs(logits.unflatten(-1, (self.stoch, self.classes)), self.unimix)

    def dynamics(self, deter: Tensor, stoch: Tensor, action: Tensor) -> Tensor:
        """(h_t, z_t, a_t) -> h_{t+1}."""
        return self.gru(self.img_in(torch.cat([stoch, action], -1)), deter)

    def dynamics_index(self, deter: Tensor, index: Tensor, action: Tensor) -> Tensor:
        """:meth:`dynamics` with z_t given as class indices (..., stoch): its first layer sums weight rows."""
        latent = self.stoch * self.classes
        pre = self.img_in.onehot_part(index, self.classes, 0)
        pre = pre + self.img_in.first_layer_part(action.to(pre.dtype), latent).to(pre.dtype)
        return self.gru(self.img_in.from_first_layer(pre), deter)

    def prior(self, deter: Tensor) -> Tensor:
        """h -> prior probabilities (..., stoch, classes) with unimix."""
        return self._probs(self.prior_net(deter))

    def posterior(self, deter: Tensor, embed: Tensor) -> Tensor:
        """(h, embed) -> posterior probabilities (..., stoch, classes) with unimix."""
        return self._probs(self.post_net(torch.cat([deter, embed], -1)))

    def sample(self, probs: Tensor) -> Tensor:
        """(..., stoch, classes) -> flattened straight-through one-hot sample (..., stoch*classes)."""
        return sample_onehot(probs).flatten(-2)

    def observe(self, embed: Tensor, action: Tensor, is_first: Tensor,
                start: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Filter a (B, T) sequence: returns deter (B,T,deter), stoch (B,T,S*K), post probs (B,T,S,K).

        ``action[:, t]`` is the action taken before observation t; the state, and that
        action, are zeroed where ``is_first`` so sequences may cross episode boundaries.
        """
        batch = embed.shape[0]
        deter, stoch = start if start is not None else self.initial(batch, embed.device)
        keep = (~is_first).to(embed.dtype).unsqueeze(-1)  # (B, T, 1)
        # The inputs known for the whole sequence enter the first layers of img_in and post_net as
        # one matmul each (see MLP.first_layer_part): the loop keeps only the recurrent products.
        # unbind (not [:, t]) so that the backward pass stacks the steps' gradients once.
        action_part = self.img_in.first_layer_part(action * keep, self.stoch * self.classes)  # (B, T, units)
        embed_part = self.post_net.first_layer_part(embed, self.deter)  # (B, T, units)
        deters, stochs, post_probs = [], [], []
        for keep_t, action_t, embed_t in zip(keep.unbind(1), action_part.unbind(1), embed_part.unbind(1)):
            x = self.img_in.from_first_layer(self.img_in.first_layer_part(stoch * keep_t, 0) + action_t)
            deter = self.gru(x, deter * keep_t)
            probs = self._probs(self.post_net.from_first_layer(self.post_net.first_layer_part(deter, 0) + embed_t))
            stoch = self.sample(probs)
            deters.append(deter)
            stochs.append(stoch)
            post_probs.append(probs)
        return torch.stack(deters, 1), torch.stack(stochs, 1), torch.stack(post_probs, 1)


def _correlation(pred: Tensor, target: Tensor) -> Tensor:
    """Pearson correlation of two flat tensors; 0 where either is constant, up to rounding: a spread below
    1e-5 (a zero-initialised head's decoded twohot, equal up to float error) tells nothing apart, and its
    correlation would be that of the rounding noise (eager and compiled code round differently)."""
    pred, target = pred.float() - pred.float().mean(), target.float() - target.float().mean()
    pred_ss, target_ss = pred.pow(2).sum(), target.pow(2).sum()
    spread = (pred_ss > 1e-10 * len(pred)) & (target_ss > 1e-10 * len(target))
    return torch.where(spread, (pred * target).sum() / (pred_ss * target_ss).sqrt().clamp_min(1e-12), torch.zeros(()))


class WorldModel(nn.Module):
    """Encoder, RSSM, image (or cells) and vector decoders, continue head and named twohot scalar heads.

    ``cells`` = (rows, cols, vocabulary size) makes the model symbolic: it reads ``cells`` instead of
    ``image``, through ``cfg.cell_net``'s encoder and decoder. ``heads`` maps a head name to whether its
    gradient reaches the representation (False: it is trained on stop-gradient features, as the paper does
    for rewards and r_sem during task-free exploration).
    """

    def __init__(self, action_dim: int, cfg: AgentConfig, heads: dict[str, bool], vector_dim: int = 0,
                 vector_binary: bool = True, cells: tuple[int, int, int] | None = None):
        super().__init__()
        self.cfg = cfg
        self.head_grads = dict(heads)
        self.vector_dim, self.vector_binary = vector_dim, vector_binary
        #: What the model reads and reconstructs: "image" (pixels) or "cells" (symbolic).
        self.obs_key = "cells" if cells is not None else "image"
        self.encoder: nn.Module
        if cells is None:
            self.encoder = ConvEncoder(cfg.cnn_depth, cfg.channels_last)
        elif cfg.cell_net == "conv":
            self.encoder = CellConvEncoder(*cells, cfg.cnn_depth)
        else:
            self.encoder = CellEncoder(cells[0] * cells[1], cells[2], cfg.units, cfg.layers)
        embed_dim = self.encoder.out_dim
        if vector_dim:
            self.vector_encoder = MLP(vector_dim, cfg.units, cfg.layers)
            embed_dim += cfg.units
        self.rssm = RSSM(embed_dim, action_dim, cfg)
        self.feat_dim = cfg.deter + cfg.stoch * cfg.classes
        self.decoder: nn.Module
        if cells is None:
            self.decoder = ConvDecoder(self.feat_dim, cfg.cnn_depth, cfg.channels_last)
        elif cfg.cell_net == "conv":
            self.decoder = CellConvDecoder(self.feat_dim, *cells, cfg.cnn_depth)
        else:
            self.decoder = CellDecoder(self.feat_dim, cells[0] * cells[1], cells[2], cfg.units, cfg.layers)
        if vector_dim:
            self.vector_decoder = MLP(self.feat_dim, cfg.units, cfg.layers, vector_dim)
        self.cont_head = MLP(self.feat_dim, cfg.units, cfg.layers, 1)
        self.heads = nn.ModuleDict({name: MLP(self.feat_dim, cfg.units, cfg.layers, cfg.bins, zero_out=True)
                                    for name in heads})
        self.twohot = TwoHot(cfg.bins)

    def embed(self, obs: Mapping[str, Tensor]) -> Tensor:
        """Observations -> (..., embed_dim): ``image`` (..., 64, 64, 3) uint8 or ``cells`` (..., rows, cols)
        ids (:attr:`obs_key`), and ``vector`` (..., D) float when the model has one."""
        x = obs[self.obs_key]
        dims = 3 if self.obs_key == "image" else 2
        lead = x.shape[:-dims]
        embed = self.encoder(x.reshape(-1, *x.shape[-dims:]))
        if self.vector_dim:
            vector = obs["vector"].float()
            embed = torch.cat([embed, self.vector_encoder(symlog(vector.reshape(-1, self.vector_dim)))], -1)
        return embed.view(*lead, -1)

    @torch.no_grad()
    def decode(self, feat: Tensor) -> Tensor:
        """The decoded observation at ``feat`` (N, F): an image (N, 64, 64, 3) uint8, or the cells' most
        likely ids (N, cells) for a symbolic model."""
        out = self.decoder(feat).float()
        if self.obs_key == "cells":
            return out.argmax(-1)
        return ((out + 0.5).clamp(0, 1) * 255).round().to(torch.uint8)

    @staticmethod
    def feat(deter: Tensor, stoch: Tensor) -> Tensor:
        """The features every head reads: cat(h, z)."""
        return torch.cat([deter, stoch], -1)

    def predict(self, name: str, feat: Tensor) -> Tensor:
        """The decoded value of scalar head ``name`` at ``feat`` (...,)."""
        return self.twohot.decode(self.heads[name](feat))

    def continuation(self, feat: Tensor) -> Tensor:
        """Probability that the episode continues after the state ``feat`` (...,)."""
        return torch.sigmoid(self.cont_head(feat).squeeze(-1).float())

    def imagine(self, actor: nn.Module, start: dict[str, Tensor], backprop: bool,
                cont_mode: bool = False) -> dict[str, Tensor | LatentFeat]:
        """Roll the prior forward ``cfg.horizon`` steps under ``actor`` (trajectory layout of actor_critic).

        ``start`` holds ``deter`` (N, deter), ``stoch`` (N, S*K) and ``cont`` (N,) of the start
        states; ``actor.sample(feat, with_entropy)`` picks the actions. ``cont`` is the continue
        head's probability, or with ``cont_mode`` its mode (0/1, the authors' code). Without gradients
        (``backprop`` False: REINFORCE actors) the features are :class:`LatentFeat`, which every
        head reads as cheaply as dense ones; a dynamics-backprop actor gets dense features.
        """
        horizon, classes = self.cfg.horizon, self.cfg.classes
        deter, stoch = start["deter"], start["stoch"]
        actions, entropies = [], []
        if backprop:
            feats = [self.feat(deter, stoch)]
            for _ in range(horizon):
                # The actor sees stop-gradient states; dynamics gradients reach it through its action.
                action, entropy = actor.sample(feats[-1].detach(), with_entropy=True)
                deter = self.rssm.dynamics(deter, stoch, action.to(stoch.dtype))
                stoch = self.rssm.sample(self.rssm.prior(deter))
                feats.append(self.feat(deter, stoch))
                actions.append(action)
                entropies.append(entropy)
        else:
            # No gradients: z stays class indices throughout (no one-hot is built), the same samples.
            feats = [LatentFeat.from_dense(deter, stoch, classes)]
            for _ in range(horizon):
                action, _ = actor.sample(feats[-1], with_entropy=False)
                deter = self.rssm.dynamics_index(deter, feats[-1].index, action)
                feats.append(LatentFeat(deter, sample_index(self.rssm.prior(deter)), classes))
                actions.append(action)
        if backprop:
            feat = torch.stack(feats)  # (H+1, N, F)
        else:
            feat = LatentFeat(torch.stack([f.deter for f in feats]), torch.stack([f.index for f in feats]), classes)
        cont = self.continuation(feat[1:])  # (H, N)
        if cont_mode:
            cont = (cont > 0.5).float()
        reach = torch.cat([start["cont"].unsqueeze(0), self.cfg.discount * cont[:-1].detach()])
        traj = {"feat": feat, "action": torch.stack(actions), "cont": cont, "weight": torch.cumprod(reach, 0)}
        if backprop:
            traj["entropy"] = torch.stack(entropies)
        return traj

    def loss(self, data: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor], dict[str, Tensor]]:
        """World-model loss on a (B, T) batch: (total, parts {name: scalar}, posterior states).

        The posterior states dict holds ``deter`` (B,T,deter) and ``stoch`` (B,T,S*K), the
        ensemble's inputs and targets and the imagination starts.
        """
        cfg = self.cfg
        embed = self.embed(data)  # (B, T, E)
        deter, stoch, post_probs = self.rssm.observe(embed, data["action"], data["is_first"])
        prior_probs = self.rssm.prior(deter)  # all steps at once, outside the loop
        kl_loss, dyn_kl, rep_kl = kl_balanced_loss(post_probs.log(), prior_probs.log(), cfg.free_nats,
                                                   cfg.dyn_scale, cfg.rep_scale)
        feat = self.feat(deter, stoch)  # (B, T, F)
        flat_feat = feat.flatten(0, 1)
        parts: dict[str, Tensor] = {}
        if self.obs_key == "cells":  # a categorical per cell: cross-entropy summed over cells, averaged over steps
            logits = self.decoder(flat_feat).float()  # (B*T, cells, vocab)
            target = data["cells"].flatten(0, 1).reshape(-1).long()
            parts["cells"] = F.cross_entropy(logits.flatten(0, 1), target, reduction="sum") / len(flat_feat)
        else:
            target_image = data["image"].flatten(0, 1).float() / 255.0 - 0.5
            # Summed over pixels, averaged over images, in one fused kernel.
            parts["image"] = (F.mse_loss(self.decoder(flat_feat).float(), target_image, reduction="sum")
                              / len(target_image))
        if self.vector_dim:
            vector_out = self.vector_decoder(flat_feat).float()
            vector = data["vector"].flatten(0, 1).float()
            if self.vector_binary:
                bce = F.binary_cross_entropy_with_logits(vector_out, vector, reduction="none")
                parts["vector"] = bce.sum(-1).mean()
            else:
                parts["vector"] = (vector_out - symlog(vector)).pow(2).sum(-1).mean()
        cont_target = (~data["is_terminal"]).flatten().float()
        parts["cont"] = F.binary_cross_entropy_with_logits(self.cont_head(flat_feat).squeeze(-1).float(), cont_target)
        detached_feat = flat_feat.detach()
        head_logits = {}
        for name, head in self.heads.items():
            head_logits[name] = head(flat_feat if self.head_grads[name] else detached_feat)
            parts[name] = self.twohot.loss(head_logits[name], data[name].flatten()).mean()
        total = sum(parts.values()) + kl_loss.mean()
        with torch.no_grad():  # how well each head tells the batch's states apart (not a loss)
            for name in self.heads:
                parts[f"{name}_fit"] = _correlation(self.twohot.decode(head_logits[name].detach()),
                                                    data[name].flatten())
        parts["dyn_kl"] = dyn_kl.mean()
        parts["rep_kl"] = rep_kl.mean()
        post = {"deter": deter, "stoch": stoch}
        return total, parts, post
