"""The standalone visual encoder: one op per slot, then flatten + linear projection.

Every encoder (standalone or supernet) returns :class:`EncoderOutput`, so the auxiliary heads (which
need the spatial map) and the policy (which needs a flat vector) plug into any of them (STYLE.md item 5:
``forward_features`` / ``forward_head`` as in timm).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from autonav.search_space.architecture import Architecture, check_channels, check_feature_dim, image_size_pair
from autonav.search_space.blocks import output_shape
from autonav.search_space.complexity import Complexity, count_complexity
from autonav.search_space.ops import build_op
from autonav.search_space.spaces import SearchSpace, get_space


class EncoderOutput(NamedTuple):
    """What every encoder returns: the last feature map ``[B, C, h, w]`` and a flat feature ``[B, D]``."""

    feature_map: Tensor
    feature: Tensor


def check_input(x: Tensor, in_channels: int, image_size: tuple[int, int]) -> None:
    """The projection is sized for one resolution; say so instead of failing inside ``nn.Linear``."""
    if x.dim() != 4 or x.shape[1] != in_channels or tuple(x.shape[-2:]) != image_size:
        raise ValueError(
            f"encoder built for input [B, {in_channels}, {image_size[0]}, {image_size[1]}], got {list(x.shape)}"
        )


class Encoder(nn.Module):
    """A fixed architecture: ``features`` (the conv encoder) then ``projection`` (flatten + linear)."""

    def __init__(
        self,
        space: str | SearchSpace,
        ops: Sequence[str],
        in_channels: int,
        image_size: int | tuple[int, int],
        feature_dim: int,
    ) -> None:
        super().__init__()
        self.space = get_space(space)
        self.in_channels = check_channels(in_channels)
        self.image_size = image_size_pair(image_size)
        self.feature_dim = check_feature_dim(feature_dim)
        self.space.indices_of(ops)  # validates names, count and membership
        self.op_names = tuple(self.space.full_ops(ops))
        specs = self.space.layer_specs(in_channels)
        self.features = nn.Sequential(*(build_op(name, spec) for name, spec in zip(self.op_names, specs)))
        self.feature_map_shape = output_shape(self.features, in_channels, self.image_size)
        flat = self.feature_map_shape[0] * self.feature_map_shape[1] * self.feature_map_shape[2]
        self.projection = nn.Linear(flat, feature_dim)

    channels_last: bool = True
    """Feed the convolutions channels-last input: oneDNN runs them faster on it here, forward and backward
    (issue 12: PPO's collector with the baseline went from 0.235 to 0.320 of the renderer's limit,
    ``benchmarks/speed/rollout_speed.py --checkpoint``); the values are the same up to summation order."""

    def forward_features(self, x: Tensor) -> Tensor:
        check_input(x, self.in_channels, self.image_size)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.features(x)

    def forward_head(self, feature_map: Tensor) -> Tensor:
        return self.projection(feature_map.flatten(1))

    def forward(self, x: Tensor) -> EncoderOutput:
        feature_map = self.forward_features(x)
        return EncoderOutput(feature_map, self.forward_head(feature_map))

    def complexity(self) -> tuple[Complexity, Complexity]:
        """``(conv encoder, projection)`` counts at the built image size; the paper's figures are the first."""
        conv = count_complexity(self.features, (self.in_channels, *self.image_size))
        head = count_complexity(self.projection, (self.projection.in_features,))
        return conv, head


def build_encoder(arch: Architecture, feature_dim: int) -> Encoder:
    """Standalone encoder for ``arch`` with fresh weights (inherited ones: ``Supernet.extract(arch)``)."""
    return Encoder(arch.space, arch.ops, arch.in_channels, arch.image_size, feature_dim)


__all__ = ["Encoder", "EncoderOutput", "build_encoder", "check_input"]
