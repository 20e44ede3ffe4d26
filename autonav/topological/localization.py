"""Siamese localisation network of the memory module: F_CNN (embedding) and F_Loc (closeness probability).

``F_CNN`` is any autonav encoder (``build_encoder(arch, feature_dim)``) followed by a linear map to
``embed_dim`` and L2 normalisation, so embeddings live on the unit sphere: Euclidean distances lie in
[0, 2] (a triplet margin of 0.5 means something) and dot products are cosines (InfoNCE, VGM-Eq. 2).
``F_Loc`` is two fully connected layers on the concatenated pair (seed §3.3). Whether two views are close
does not depend on which one is the node and which one the current view, so the head is made symmetric by
averaging its logits over both orders; :meth:`LocalizationNet.similarity` is the probability of TM-Eq. 1 that
``GraphMemory.update`` thresholds.

Losses (seed §3.3 and supplement §5.2):

* :func:`triplet_loss` -- ``max(0, m + d(e, e_pos) - d(e, e_neg))`` with Euclidean ``d``;
* :func:`classification_loss` -- the seed's ``L_classify`` as a binary cross-entropy to be minimised:
  ``-log F_Loc([e, e_pos]) - log(1 - F_Loc([e, e_neg]))``;
* :func:`info_nce_loss` -- VGM-Eq. 2, the other items of the batch being the negatives;
* :func:`panorama_shuffle` -- the supplement's augmentation: vertical strips rotated by a random offset,
  i.e. the same place seen with another heading.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from autonav.search_space.architecture import Architecture
from autonav.search_space.encoder import build_encoder

HIDDEN_DIM = 256
"""F_Loc's hidden width: what the retrain trains and every topological agent's F_Loc head has."""


class LocalizationNet(nn.Module):
    """F_CNN (encoder + linear + L2 norm) and the symmetric two-layer F_Loc head."""

    def __init__(self, encoder: nn.Module, feature_dim: int, embed_dim: int = 128, hidden_dim: int = HIDDEN_DIM) -> None:
        super().__init__()
        for name, value in (("feature_dim", feature_dim), ("embed_dim", embed_dim), ("hidden_dim", hidden_dim)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        self.encoder = encoder
        self.feature_dim = feature_dim
        self.embed_dim = embed_dim
        self.hidden_dim = hidden_dim
        self.projection = nn.Linear(feature_dim, embed_dim)
        self.head = nn.Sequential(nn.Linear(2 * embed_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1))

    def embed(self, images: Tensor) -> Tensor:
        """e = F_CNN(o): ``[N, 4, H, W]`` RGB-D (``observations_to_image``) -> unit vectors ``[N, embed_dim]``."""
        feature = self.encoder(images).feature
        if feature.dim() != 2 or feature.shape[1] != self.feature_dim:
            raise ValueError(f"encoder feature: expected [N, {self.feature_dim}], got {list(feature.shape)}")
        return F.normalize(self.projection(feature), dim=-1)

    def pair_logits(self, a: Tensor, b: Tensor) -> Tensor:
        """F_Loc([a, b]) before the sigmoid, ``[..., d] x [..., d] -> [...]``; symmetric in ``a`` and ``b``."""
        if a.shape != b.shape or a.shape[-1] != self.embed_dim:
            raise ValueError(f"pair_logits: expected two [..., {self.embed_dim}] tensors of one shape, "
                             f"got {list(a.shape)} and {list(b.shape)}")
        forward = self.head(torch.cat([a, b], dim=-1))
        backward = self.head(torch.cat([b, a], dim=-1))
        return (0.5 * (forward + backward)).squeeze(-1)

    def similarity(self, nodes: Tensor, e: Tensor) -> Tensor:
        """TM-Eq. 1's F_Loc([e_node, e_t]) as probabilities: nodes ``[B, N, d]``, current ``[B, d]`` -> ``[B, N]``."""
        if nodes.dim() != 3 or e.dim() != 2 or nodes.shape[0] != e.shape[0] or nodes.shape[2] != e.shape[1]:
            raise ValueError(f"similarity: expected nodes [B, N, d] and e [B, d], got {list(nodes.shape)} "
                             f"and {list(e.shape)}")
        return torch.sigmoid(self.pair_logits(nodes, e.unsqueeze(1).expand_as(nodes)))


def build_localization_net(arch: Architecture, feature_dim: int, embed_dim: int = 128,
                           hidden_dim: int = HIDDEN_DIM) -> LocalizationNet:
    """A fresh F_CNN + F_Loc on a standalone encoder of ``arch`` (its own weights, not F_vis's)."""
    return LocalizationNet(build_encoder(arch, feature_dim), feature_dim, embed_dim, hidden_dim)


def _distance(x: Tensor, y: Tensor) -> Tensor:
    return torch.linalg.vector_norm(x - y, dim=-1)


def triplet_loss(anchor: Tensor, positive: Tensor, negative: Tensor, margin: float = 0.5) -> Tensor:
    """L_triplet (seed §3.3): mean of ``max(0, m + d(a, p) - d(a, n))``, Euclidean ``d``."""
    return F.relu(margin + _distance(anchor, positive) - _distance(anchor, negative)).mean()


def classification_loss(net: LocalizationNet, anchor: Tensor, positive: Tensor, negative: Tensor) -> Tensor:
    """L_classify (seed §3.3), negated to be minimised: BCE with F_Loc(a, p) -> 1 and F_Loc(a, n) -> 0.

    The two terms are summed per triplet, as in the seed, and averaged over the batch.
    """
    pos = net.pair_logits(anchor, positive)
    neg = net.pair_logits(anchor, negative)
    return (F.binary_cross_entropy_with_logits(pos, torch.ones_like(pos))
            + F.binary_cross_entropy_with_logits(neg, torch.zeros_like(neg)))


def info_nce_loss(e: Tensor, e_pos: Tensor, temperature: float = 0.1) -> Tensor:
    """VGM-Eq. 2: ``-log exp(e_i.e'_i / t) / sum_j exp(e_i.e'_j / t)``, mean over the batch.

    ``e_pos[i]`` is the positive of ``e[i]``; the other ``e_pos[j]`` are its negatives. The inputs are used
    as given (``LocalizationNet.embed`` already returns unit vectors, so the dot products are cosines).
    """
    if e.dim() != 2 or e.shape != e_pos.shape:
        raise ValueError(f"info_nce_loss: expected two [B, d] tensors of one shape, got {list(e.shape)} "
                         f"and {list(e_pos.shape)}")
    if temperature <= 0:
        raise ValueError(f"temperature: expected > 0, got {temperature}")
    logits = e @ e_pos.t() / temperature
    return F.cross_entropy(logits, torch.arange(e.shape[0], device=e.device))


def panorama_shuffle(images: Tensor, patches: int = 12, generator: torch.Generator | None = None) -> Tensor:
    """Supplement §5.2 augmentation: cut the width into ``patches`` strips and rotate their order.

    Image ``b`` gets a random offset ``k_b`` in ``[1, patches)`` (never 0, so the view always changes when
    ``patches > 1``) and strip ``i`` of the output is strip ``(i + k_b) mod patches`` of the input, e.g.
    ``{0, 1, ..., 11} -> {3, 4, ..., 11, 0, 1, 2}``: on a 360-degree panorama this is the same place seen
    with another heading. ``images`` is ``[B, C, H, W]``; ``W`` must be divisible by ``patches``.
    """
    if images.dim() != 4:
        raise ValueError(f"panorama_shuffle: expected [B, C, H, W], got {list(images.shape)}")
    if isinstance(patches, bool) or not isinstance(patches, int) or patches < 1:
        raise ValueError(f"patches: expected a positive integer, got {patches!r}")
    b, c, h, w = images.shape
    if w % patches:
        raise ValueError(f"patches: image width {w} is not divisible by {patches}")
    if patches == 1 or b == 0:
        return images.clone()
    strip = w // patches
    offsets = torch.randint(1, patches, (b,), generator=generator,
                            device=generator.device if generator is not None else None)
    columns = (torch.arange(w, device=offsets.device)[None, :] + offsets[:, None] * strip) % w  # [B, W]
    index = columns.to(images.device)[:, None, None, :].expand(b, c, h, w)
    return images.gather(3, index)
