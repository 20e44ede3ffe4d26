"""The torch building blocks of the registered ops (:mod:`autonav.search_space.ops` builds them on demand).

The conventions they implement ("same" padding, GroupNorm(8), ELU, bias only on plain convs, the smallest
channel / stride adapter) are described in :mod:`autonav.search_space.ops`, next to the registry.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from autonav.search_space.layer_spec import GN_GROUPS, LayerSpec, make_divisible


class SameConv2d(nn.Conv2d):
    """``nn.Conv2d`` that runs in fp32 under CPU autocast when its padding exceeds the input (a 7x7 conv on a
    2x2 map). There, on this project's AMD EPYC CPU with torch 2.13, oneDNN's bf16 backward for the weights
    is not deterministic: the weight gradient of a 128-channel 5x5 conv on 1x1, or 7x7 on 1x1 and 2x2, differed
    on every one of 29 repeated identical calls (``benchmarks/bf16_conv_determinism.py``). That broke same-seed
    searches at 32x32 and twice made one fail on a NaN, once traced to a supernet weight
    (``benchmarks/evidence/repeat_search.py`` runs, issue 14's note); tests/test_search_space.py pins the fix. Such
    maps are tiny, so fp32 costs nothing."""

    def forward(self, x: Tensor) -> Tensor:
        if x.device.type == "cpu" and torch.is_autocast_enabled("cpu") and min(x.shape[-2:]) < max(self.padding):
            with torch.autocast("cpu", enabled=False):
                return super().forward(x.float())
        return super().forward(x)


class ConvNormAct(nn.Sequential):
    """k×k conv ("same" padding) -> GroupNorm(8) -> optional ELU: the skeleton's basic layer."""

    def __init__(
        self, cin: int, cout: int, kernel: int, stride: int = 1, *, groups: int = 1, bias: bool = True, act: bool = True
    ) -> None:
        layers: list[nn.Module] = [
            SameConv2d(cin, cout, kernel, stride, padding=kernel // 2, groups=groups, bias=bias),
            nn.GroupNorm(GN_GROUPS, cout),
        ]
        if act:
            layers.append(nn.ELU())
        super().__init__(*layers)


class Subsample(nn.Module):
    """Parameter-free strided subsampling (a 1×1 pool): gives identity the layer's stride."""

    def __init__(self, stride: int) -> None:
        super().__init__()
        self.stride = stride

    def forward(self, x: Tensor) -> Tensor:
        return x[:, :, :: self.stride, :: self.stride]

    def extra_repr(self) -> str:
        return f"stride={self.stride}"


def channel_adapter(spec: LayerSpec) -> list[nn.Module]:
    """1×1 conv + GroupNorm projection when the op itself keeps the channel count, else nothing."""
    if spec.in_channels == spec.out_channels:
        return []
    return [ConvNormAct(spec.in_channels, spec.out_channels, 1, bias=False, act=False)]


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1×1 expand -> depthwise k×k (carries the stride) -> 1×1 linear project.

    GroupNorm(8) after each conv, ELU after the first two (the skeleton's activation instead of ReLU6),
    residual connection when the stride is 1 and channels are unchanged, as in MobileNetV2.
    """

    def __init__(self, spec: LayerSpec, kernel: int, expansion: int) -> None:
        super().__init__()
        hidden = make_divisible(spec.in_channels * expansion)
        self.expand = ConvNormAct(spec.in_channels, hidden, 1, bias=False)
        self.depthwise = ConvNormAct(hidden, hidden, kernel, spec.stride, groups=hidden, bias=False)
        self.project = ConvNormAct(hidden, spec.out_channels, 1, bias=False, act=False)
        self.use_residual = spec.stride == 1 and spec.in_channels == spec.out_channels

    def forward(self, x: Tensor) -> Tensor:
        out = self.project(self.depthwise(self.expand(x)))
        return out + x if self.use_residual else out


class BasicBlock(nn.Module):
    """ResNet's BasicBlock (He et al. 2016): 3×3 conv (carries the stride) -> 3×3 conv, plus a shortcut.

    ``relu(norm(conv(relu(norm(conv(x))))) + shortcut(x))``; the shortcut is the identity when stride and
    channels are unchanged, else ResNet's projection (1×1 conv with the stride + GroupNorm, option B).
    Convs have no bias because a GroupNorm follows each, as in torchvision's ResNet.
    """

    def __init__(self, spec: LayerSpec) -> None:
        super().__init__()
        self.conv1 = ConvNormAct(spec.in_channels, spec.out_channels, 3, spec.stride, bias=False, act=False)
        self.conv2 = ConvNormAct(spec.out_channels, spec.out_channels, 3, bias=False, act=False)
        self.relu = nn.ReLU()
        self.shortcut: nn.Module = nn.Identity()
        if spec.stride != 1 or spec.in_channels != spec.out_channels:
            self.shortcut = ConvNormAct(spec.in_channels, spec.out_channels, 1, spec.stride, bias=False, act=False)

    def forward(self, x: Tensor) -> Tensor:
        out = self.conv2(self.relu(self.conv1(x)))
        return self.relu(out + self.shortcut(x))


def output_shape(module: nn.Module, in_channels: int, size: tuple[int, int]) -> tuple[int, ...]:
    """Shape ``(C, h, w)`` produced by ``module`` on one ``in_channels × size`` input (SB3's dummy forward)."""
    was_training = module.training
    module.eval()
    try:
        with torch.no_grad():
            out = module(torch.zeros(1, in_channels, *size))
    finally:
        module.train(was_training)
    return tuple(out.shape[1:])


__all__ = ["BasicBlock", "ConvNormAct", "InvertedResidual", "Subsample", "channel_adapter", "output_shape"]
