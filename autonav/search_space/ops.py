"""Candidate operations of the search spaces, kept in a registry by stable string name (timm style).

Every op is built by a factory ``(LayerSpec) -> nn.Module`` and maps ``[B, in, H, W]`` to
``[B, out, ceil(H / stride), ceil(W / stride)]`` (``maxpool2x2``, SplitNet's fixed pool, gives
``floor(H / 2)``), so all candidates of one layer are interchangeable (STYLE.md item 8).

Conventions shared by all ops:

* "same" padding ``k // 2`` for every k×k conv and pool. With it, ``floor((H + 2*(k//2) - k) / s) + 1 =
  floor((H - 1) / s) + 1`` for every odd ``k``, so conv1x1 … conv7x7 and maxpool3x3 agree at *any*
  resolution and stride. (Padding 2 on the 7×7 stem, which SplitNet may use, gives the same 64×64 map at
  256 but differs at e.g. 65, which would break weight sharing.)
* GroupNorm with 8 groups after every conv (the paper's skeleton); ELU as the non-linearity.
* Plain convs keep ``bias=True`` (PyTorch's default, which SplitNet uses; the paper's 208.57M only comes
  out with the bias adds counted, see :mod:`autonav.search_space.complexity`). Convs inside the inverted
  residual and the adapters have no bias, as in MobileNetV2/timm, because a GroupNorm follows directly.
* ``basic3`` (ResNet's BasicBlock, used by the fixed reference space R18) keeps ResNet's ReLU and its
  bias-free convs; only its normalisation is the GroupNorm(8) of every other op.
* Ops that cannot change channels or resolution by themselves get the smallest adapter that does:
  pooling carries the layer's stride itself (padding 1 for 3×3); identity uses parameter-free strided
  subsampling (``x[..., ::s, ::s]``, a 1×1 pool) for the stride; both add a 1×1 conv + GroupNorm
  projection (ResNet's projection shortcut, no activation) only where the channel count changes.
"""

from __future__ import annotations

import fnmatch
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from autonav.errors import ArchitectureError

GN_GROUPS = 8
"""GroupNorm groups used by every op (the paper: "GroupNorm with 8 groups")."""


@dataclass(frozen=True)
class LayerSpec:
    """Shape contract of one layer: every candidate maps ``in_channels`` to ``out_channels`` at ``stride``."""

    in_channels: int
    out_channels: int
    stride: int

    def __post_init__(self) -> None:
        if self.in_channels < 1 or self.out_channels < 1 or self.stride < 1:
            raise ValueError(f"LayerSpec needs positive channels and stride, got {self}")
        if self.out_channels % GN_GROUPS:
            raise ValueError(f"out_channels={self.out_channels} is not divisible by {GN_GROUPS} GroupNorm groups")

    def output_size(self, size: int) -> int:
        """Spatial size after a "same"-padded op of this stride: ``ceil(size / stride)``."""
        return (size - 1) // self.stride + 1


OpFactory = Callable[[LayerSpec], nn.Module]


@dataclass(frozen=True)
class OpInfo:
    """A registry entry: the stable name (used in JSON files), a short code (used in arch strings)."""

    name: str
    short: str
    factory: OpFactory
    description: str

    def build(self, spec: LayerSpec) -> nn.Module:
        """Instantiate the op for one layer."""
        return self.factory(spec)


_REGISTRY: dict[str, OpInfo] = {}


def register_op(
    name: str, short: str, description: str = "", *, overwrite: bool = False
) -> Callable[[OpFactory], OpFactory]:
    """Decorator registering ``factory`` under ``name``; warns on overwrite, refuses a taken short code."""
    if not name or not short or any(c in name + short for c in ":-, "):
        raise ValueError(f"op name {name!r} / short code {short!r} must be non-empty without ':', '-', ',' or spaces")

    def decorator(factory: OpFactory) -> OpFactory:
        if name in _REGISTRY:
            if not overwrite:
                raise ValueError(f"op {name!r} is already registered (pass overwrite=True to replace it)")
            warnings.warn(f"overwriting registered op {name!r}", stacklevel=2)
        for other in _REGISTRY.values():
            if other.name != name and short in (other.short, other.name):
                raise ValueError(f"short code {short!r} of op {name!r} clashes with op {other.name!r}")
        _REGISTRY[name] = OpInfo(name, short, factory, description or (factory.__doc__ or "").strip())
        return factory

    return decorator


def list_ops(pattern: str | None = None) -> list[str]:
    """Registered op names (sorted), optionally filtered by a shell pattern such as ``"sepconv*"``."""
    names = sorted(_REGISTRY)
    return [n for n in names if fnmatch.fnmatchcase(n, pattern)] if pattern else names


def get_op(name: str) -> OpInfo:
    """The registry entry for ``name``, accepting the short code too; unknown names list the known ones."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    for info in _REGISTRY.values():
        if info.short == name:
            return info
    raise ArchitectureError(f"unknown op {name!r} (known: {', '.join(list_ops())})")


def build_op(name: str, spec: LayerSpec) -> nn.Module:
    """Build op ``name`` for a layer with shape contract ``spec``."""
    return get_op(name).build(spec)


def make_divisible(value: float, divisor: int = GN_GROUPS) -> int:
    """Round channels to a multiple of ``divisor`` without going 10% below (timm's ``make_divisible``).

    Needed because GroupNorm(8) must divide the expanded width: with an RGB stem ``3 * 3 = 9`` channels
    would not split into 8 groups (9 -> 16, 18 -> 24, 12 -> 16, 24 -> 24; 32+ are already multiples).
    """
    rounded = max(divisor, int(value + divisor / 2) // divisor * divisor)
    if rounded < 0.9 * value:
        rounded += divisor
    return rounded


# --------------------------------------------------------------------------------------------------------
# Building blocks


class ConvNormAct(nn.Sequential):
    """k×k conv ("same" padding) -> GroupNorm(8) -> optional ELU: the skeleton's basic layer."""

    def __init__(
        self, cin: int, cout: int, kernel: int, stride: int = 1, *, groups: int = 1, bias: bool = True, act: bool = True
    ) -> None:
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2, groups=groups, bias=bias),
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


def _channel_adapter(spec: LayerSpec) -> list[nn.Module]:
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


# --------------------------------------------------------------------------------------------------------
# Registered candidates


def _conv(kernel: int) -> OpFactory:
    def factory(spec: LayerSpec) -> nn.Module:
        return ConvNormAct(spec.in_channels, spec.out_channels, kernel, spec.stride)

    factory.__doc__ = f"{kernel}x{kernel} conv + GroupNorm(8) + ELU, stride of the layer, padding {kernel // 2}."
    return factory


def _sepconv(kernel: int, expansion: int) -> OpFactory:
    def factory(spec: LayerSpec) -> nn.Module:
        return InvertedResidual(spec, kernel, expansion)

    factory.__doc__ = f"MobileNetV2 inverted residual, depthwise {kernel}x{kernel}, expansion {expansion}."
    return factory


for _k in (1, 3, 5, 7):
    register_op(f"conv{_k}x{_k}", f"c{_k}")(_conv(_k))
for _k in (3, 5, 7):
    for _e in (3, 6):
        register_op(f"sepconv{_k}x{_k}_e{_e}", f"s{_k}e{_e}")(_sepconv(_k, _e))


@register_op("maxpool3x3", "p3")
def _maxpool3x3(spec: LayerSpec) -> nn.Module:
    """3x3 max pool (padding 1) carrying the layer's stride; 1x1 conv + GroupNorm adapter if channels change."""
    return nn.Sequential(nn.MaxPool2d(3, spec.stride, padding=1), *_channel_adapter(spec))


@register_op("maxpool2x2", "p2")
def _maxpool2x2(spec: LayerSpec) -> nn.Module:
    """SplitNet's fixed 2x2/2 max pool (floor); 1x1 conv + GroupNorm adapter if channels change."""
    if spec.stride != 2:
        raise ValueError(f"maxpool2x2 only implements stride 2, the layer has stride {spec.stride}")
    return nn.Sequential(nn.MaxPool2d(2, 2), *_channel_adapter(spec))


@register_op("basic3", "b3")
def _basic3(spec: LayerSpec) -> nn.Module:
    """ResNet BasicBlock: two 3x3 convs + GroupNorm, ReLU; identity or 1x1 projection shortcut."""
    return BasicBlock(spec)


@register_op("identity", "id")
def _identity(spec: LayerSpec) -> nn.Module:
    """Identity; strided subsampling for the layer's stride and a 1x1 conv + GroupNorm adapter for channels."""
    layers: list[nn.Module] = []
    if spec.stride > 1:
        layers.append(Subsample(spec.stride))
    layers.extend(_channel_adapter(spec))
    return nn.Sequential(*layers) if layers else nn.Identity()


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
