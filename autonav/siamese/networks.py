"""The SCNN, its contrastive loss, and the DQN's Q-network (seed Tables 2 and 3), with the architecture JSON
as the pluggable backbone of either.

Both networks read images as float ``[B, C, H, W]`` in [0, 1]: RGB / 255, then (``rgbd``) depth / far, the
env's normalised depth sensor (:func:`images_to_input`).

* :class:`SeedScnn` (Table 2): conv3x3 3->16 and 16->32 with padding, a 2x2 max pool, conv3x3 32->16 and
  16->8 without; the flat map is the embedding (at 32x32, 8 x 12 x 12 = 1152 values).
* :class:`ArchEmbedding`: an :func:`autonav.search_space.build_encoder` encoder, its projection as the
  embedding (the searched encoder or SplitNet).
* :class:`SiameseNet`: one backbone ``f`` for both images, the dissimilarity ``||f(I1) - f(I2)||``
  (SR-Eq. 2; the seed's text says Euclidean, its formula writes an L1 norm: we follow the text).
* :func:`contrastive_loss`: the loss the seed trains it with.
* :class:`SeedQExtractor` (Table 3): two 5x5 convs, 16 and 32 channels with "same" padding, on the view and
  the goal picture stacked channel-wise; with SB3's one linear layer after it (``net_arch=[]``) this is the
  whole Table 3 network. At 32x32 the linear layer takes 32 x 32 x 32 = 32768 values, the seed's figure.
* :class:`ArchQExtractor`: the architecture JSON's encoder on the view and on the goal picture (one set of
  weights), their features joined.

A network is rebuilt from a plain-data spec (:func:`scnn_spec` / :func:`build_scnn`, :func:`q_spec` /
:func:`build_q_values`), which is what checkpoints store next to the weights.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import Tensor, nn

from autonav.errors import ArchitectureError, CheckpointError
from autonav.search_space import Architecture, build_encoder


def images_to_input(rgb: np.ndarray | Tensor, depth: np.ndarray | Tensor | None = None) -> Tensor:
    """uint8 ``[N, H, W, 3]`` RGB (and ``[N, H, W]`` or ``[N, H, W, 1]`` depth in [0, 1]) -> float ``[N, C, H, W]``."""
    x = torch.as_tensor(np.asarray(rgb)).float().div(255.0).permute(0, 3, 1, 2)
    if depth is None:
        return x.contiguous()
    d = torch.as_tensor(np.asarray(depth, dtype=np.float32))
    if d.dim() == 4:
        d = d[..., 0]
    return torch.cat([x, d[:, None]], dim=1).contiguous()


# -- the SCNN ----------------------------------------------------------------------------------------------
class SeedScnn(nn.Module):
    """The seed's SCNN branch (Table 2); the flattened last map is the embedding."""

    def __init__(self, in_channels: int = 3) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, 16, 3, padding=1), nn.ReLU(),
            nn.Conv2d(16, 32, 3, padding=1), nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(32, 16, 3), nn.ReLU(),
            nn.Conv2d(16, 8, 3),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.features(x).flatten(1)


class ArchEmbedding(nn.Module):
    """An architecture JSON's encoder as an SCNN branch: its projection is the embedding."""

    def __init__(self, arch: Architecture, embed_dim: int) -> None:
        super().__init__()
        self.encoder = build_encoder(arch, embed_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.encoder(x).feature


class SiameseNet(nn.Module):
    """Two images through one branch ``f``; :meth:`forward` is their dissimilarity (SR-Eq. 2)."""

    def __init__(self, branch: nn.Module) -> None:
        super().__init__()
        self.branch = branch

    def embed(self, x: Tensor) -> Tensor:
        """``f(x)``: ``[B, C, H, W]`` -> ``[B, E]``."""
        return self.branch(x)

    def forward(self, a: Tensor, b: Tensor) -> Tensor:
        """``||f(a) - f(b)||_2`` per pair, ``[B]``."""
        return pair_distance(self.embed(a), self.embed(b))


def pair_distance(fa: Tensor, fb: Tensor) -> Tensor:
    """Euclidean distance of two embedding batches, ``[B]`` (SR-Eq. 2). The small epsilon keeps the gradient
    finite when the two embeddings coincide."""
    return torch.sqrt(((fa - fb) ** 2).sum(dim=1) + 1e-12)


def contrastive_loss(distance: Tensor, label: Tensor, margin: float = 1.0) -> Tensor:
    """Mean contrastive loss of a batch (Hadsell, Chopra & LeCun, CVPR 2006, §2.1), which the seed
    names as its training loss without writing it out (§3.2)::

        L = (1 - Y) * D^2 / 2  +  Y * max(0, m - D)^2 / 2

    with ``D`` the dissimilarity of SR-Eq. 2, ``Y = 0`` for a pair of the same place and ``Y = 1``
    otherwise (the seed's labels), ``m`` the margin: similar pairs are pulled together, dissimilar ones
    pushed at least ``m`` apart and then left alone.
    """
    y = label.to(distance.dtype)
    return ((1.0 - y) * 0.5 * distance ** 2 + y * 0.5 * torch.clamp(margin - distance, min=0.0) ** 2).mean()


def scnn_spec(backbone: str | Architecture, in_channels: int, image_size: tuple[int, int],
              embed_dim: int = 128) -> dict[str, Any]:
    """The plain-data description a checkpoint stores; ``backbone``: ``"seed"`` or an architecture whose
    ``in_channels`` must be the SCNN's (else one :class:`ArchitectureError`)."""
    spec: dict[str, Any] = {"backbone": "seed", "in_channels": int(in_channels), "image_size": list(image_size)}
    if isinstance(backbone, Architecture):
        check_backbone(backbone, in_channels, image_size, "the SCNN")
        spec.update(backbone=backbone.to_string(), embed_dim=int(embed_dim))
    elif backbone != "seed":
        raise ArchitectureError(f"backbone: expected 'seed' or an architecture, got {backbone!r}")
    spec["embed_dim"] = embedding_size(build_scnn(spec, check=False), spec)
    return spec


def check_backbone(arch: Architecture, in_channels: int, image_size: tuple[int, int], who: str) -> None:
    """An architecture JSON used as ``who``'s backbone must take its images: channels and size."""
    if arch.in_channels != in_channels:
        raise ArchitectureError(f"in_channels: {who} reads {in_channels}-channel images "
                                f"({'RGB' if in_channels == 3 else 'RGB-D' if in_channels == 4 else 'other'}), "
                                f"but the backbone architecture {arch.to_string()} takes {arch.in_channels}; "
                                f"export it with {in_channels} input channels or change siamese.*.input")
    if tuple(arch.image_size) != tuple(image_size):
        raise ArchitectureError(f"image_size: {who} reads {list(image_size)} images, but the backbone architecture "
                                f"is built for {list(arch.image_size)}; export it at that size")


def _architecture(spec: Mapping[str, Any]) -> Architecture:
    return Architecture.from_string(str(spec["backbone"]), int(spec["in_channels"]), tuple(spec["image_size"]))


def build_scnn(spec: Mapping[str, Any], check: bool = True) -> SiameseNet:
    """A fresh SCNN from :func:`scnn_spec`'s description (``check``: its embedding size is the stored one)."""
    if spec["backbone"] == "seed":
        net = SiameseNet(SeedScnn(int(spec["in_channels"])))
    else:
        net = SiameseNet(ArchEmbedding(_architecture(spec), int(spec["embed_dim"])))
    if check and embedding_size(net, spec) != int(spec["embed_dim"]):
        raise CheckpointError(f"SCNN spec: its embedding has {embedding_size(net, spec)} values, the spec says "
                              f"{spec['embed_dim']}")
    return net


def embedding_size(net: SiameseNet, spec: Mapping[str, Any], image_size: tuple[int, int] | None = None) -> int:
    """Values in the embedding of one ``image_size`` image (default: the spec's); one dummy forward."""
    h, w = image_size or tuple(spec["image_size"])
    with torch.no_grad():
        return int(net.embed(torch.zeros(1, int(spec["in_channels"]), int(h), int(w))).shape[1])


# -- the Q-network -----------------------------------------------------------------------------------------
class SeedQExtractor(BaseFeaturesExtractor):
    """Table 3's two 5x5 convs (16, 32, "same" padding, ReLU) on ``[view, goal]`` stacked; flat map out."""

    def __init__(self, observation_space: spaces.Box) -> None:
        channels, h, w = observation_space.shape
        super().__init__(observation_space, features_dim=32 * h * w)
        self.features = nn.Sequential(nn.Conv2d(channels, 16, 5, padding=2), nn.ReLU(),
                                      nn.Conv2d(16, 32, 5, padding=2), nn.ReLU(), nn.Flatten())

    def forward(self, observations: Tensor) -> Tensor:
        return self.features(observations)


class ArchQExtractor(BaseFeaturesExtractor):
    """The architecture JSON's encoder on the view and on the goal (shared weights), features joined."""

    def __init__(self, observation_space: spaces.Box, arch: str, image_size: tuple[int, int],
                 feature_dim: int = 128) -> None:
        channels = observation_space.shape[0]
        super().__init__(observation_space, features_dim=2 * feature_dim)
        self.view_channels = channels // 2
        self.encoder = build_encoder(Architecture.from_string(arch, self.view_channels, image_size), feature_dim)

    def forward(self, observations: Tensor) -> Tensor:
        view, goal = observations[:, :self.view_channels], observations[:, self.view_channels:]
        both = self.encoder(torch.cat([view, goal], dim=0)).feature
        return torch.cat(torch.chunk(both, 2, dim=0), dim=1)


def q_spec(backbone: str | Architecture, in_channels: int, image_size: tuple[int, int], num_actions: int,
           feature_dim: int = 128) -> dict[str, Any]:
    """Plain data that rebuilds the Q-network (``in_channels``: of one image; the input holds two)."""
    spec: dict[str, Any] = {"backbone": "seed", "in_channels": int(in_channels), "image_size": list(image_size),
                            "num_actions": int(num_actions)}
    if isinstance(backbone, Architecture):
        check_backbone(backbone, in_channels, image_size, "the Q-network")
        spec.update(backbone=backbone.to_string(), feature_dim=int(feature_dim))
    elif backbone != "seed":
        raise ArchitectureError(f"backbone: expected 'seed' or an architecture, got {backbone!r}")
    return spec


def q_observation_space(spec: Mapping[str, Any]) -> spaces.Box:
    """The DQN's observation: uint8 ``[2C, H, W]``, the view's channels then the goal picture's."""
    h, w = spec["image_size"]
    return spaces.Box(0, 255, (2 * int(spec["in_channels"]), int(h), int(w)), np.uint8)


def policy_kwargs(spec: Mapping[str, Any]) -> dict[str, Any]:
    """SB3 ``DQN(policy_kwargs=...)`` of the spec: the extractor, then one linear layer (``net_arch=[]``)."""
    if spec["backbone"] == "seed":
        return {"features_extractor_class": SeedQExtractor, "net_arch": []}
    return {"features_extractor_class": ArchQExtractor, "net_arch": [],
            "features_extractor_kwargs": {"arch": spec["backbone"], "image_size": tuple(spec["image_size"]),
                                          "feature_dim": int(spec["feature_dim"])}}


class QValues(nn.Module):
    """The trained Q-network outside SB3: the same modules and state-dict keys as SB3's ``QNetwork``
    (``features_extractor.*``, ``q_net.0.*``), so ``model.q_net.state_dict()`` loads into it as it is."""

    def __init__(self, spec: Mapping[str, Any]) -> None:
        super().__init__()
        space = q_observation_space(spec)
        kwargs = policy_kwargs(spec)
        extractor = kwargs["features_extractor_class"]
        self.features_extractor = extractor(space, **kwargs.get("features_extractor_kwargs", {}))
        self.q_net = nn.Sequential(nn.Linear(self.features_extractor.features_dim, int(spec["num_actions"])))

    def forward(self, observations: Tensor) -> Tensor:
        """``[B, 2C, H, W]`` uint8 or float in [0, 255] -> Q-values ``[B, A]`` (divided by 255 here, as SB3 does)."""
        return self.q_net(self.features_extractor(observations.float() / 255.0))


def build_q_values(spec: Mapping[str, Any], state: Mapping[str, Tensor] | None = None, where: str = "") -> QValues:
    """:class:`QValues` of ``spec``, with ``state`` loaded (a mismatch is one :class:`CheckpointError`)."""
    net = QValues(spec)
    if state is not None:
        try:
            net.load_state_dict(dict(state))
        except RuntimeError as err:
            first = str(err).strip().splitlines()[0]
            raise CheckpointError(f"{where}: the Q-network's weights do not fit its spec ({first})") from None
    return net.eval()


__all__ = ["ArchEmbedding", "ArchQExtractor", "QValues", "SeedQExtractor", "SeedScnn", "SiameseNet",
           "build_q_values", "build_scnn", "check_backbone", "contrastive_loss", "embedding_size",
           "images_to_input", "pair_distance", "policy_kwargs", "q_observation_space", "q_spec", "scnn_spec"]
