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

The registry imports no torch: the built-in factories import their blocks from
:mod:`autonav.search_space.blocks` when first called, so spaces and architectures (which only need op
names and short codes) are defined and validated without torch.
"""

from __future__ import annotations

import fnmatch
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from autonav.errors import ArchitectureError
from autonav.search_space.layer_spec import GN_GROUPS, LayerSpec, make_divisible

if TYPE_CHECKING:
    from torch import nn

OpFactory = Callable[[LayerSpec], "nn.Module"]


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


# --------------------------------------------------------------------------------------------------------
# Registered candidates (their torch blocks live in autonav.search_space.blocks)


def _conv(kernel: int) -> OpFactory:
    def factory(spec: LayerSpec) -> nn.Module:
        from autonav.search_space.blocks import ConvNormAct

        return ConvNormAct(spec.in_channels, spec.out_channels, kernel, spec.stride)

    factory.__doc__ = f"{kernel}x{kernel} conv + GroupNorm(8) + ELU, stride of the layer, padding {kernel // 2}."
    return factory


def _sepconv(kernel: int, expansion: int) -> OpFactory:
    def factory(spec: LayerSpec) -> nn.Module:
        from autonav.search_space.blocks import InvertedResidual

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
    from torch import nn

    from autonav.search_space.blocks import channel_adapter

    return nn.Sequential(nn.MaxPool2d(3, spec.stride, padding=1), *channel_adapter(spec))


@register_op("maxpool2x2", "p2")
def _maxpool2x2(spec: LayerSpec) -> nn.Module:
    """SplitNet's fixed 2x2/2 max pool (floor); 1x1 conv + GroupNorm adapter if channels change."""
    if spec.stride != 2:
        raise ValueError(f"maxpool2x2 only implements stride 2, the layer has stride {spec.stride}")
    from torch import nn

    from autonav.search_space.blocks import channel_adapter

    return nn.Sequential(nn.MaxPool2d(2, 2), *channel_adapter(spec))


@register_op("basic3", "b3")
def _basic3(spec: LayerSpec) -> nn.Module:
    """ResNet BasicBlock: two 3x3 convs + GroupNorm, ReLU; identity or 1x1 projection shortcut."""
    from autonav.search_space.blocks import BasicBlock

    return BasicBlock(spec)


@register_op("identity", "id")
def _identity(spec: LayerSpec) -> nn.Module:
    """Identity; strided subsampling for the layer's stride and a 1x1 conv + GroupNorm adapter for channels."""
    from torch import nn

    from autonav.search_space.blocks import Subsample, channel_adapter

    layers: list[nn.Module] = []
    if spec.stride > 1:
        layers.append(Subsample(spec.stride))
    layers.extend(channel_adapter(spec))
    return nn.Sequential(*layers) if layers else nn.Identity()


_MOVED_TO_BLOCKS = ("BasicBlock", "ConvNormAct", "InvertedResidual", "Subsample", "output_shape")


def __getattr__(name: str) -> Any:
    """The torch blocks now live in :mod:`~autonav.search_space.blocks`; still importable from here."""
    if name in _MOVED_TO_BLOCKS:
        from autonav.search_space import blocks

        return getattr(blocks, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["GN_GROUPS", "LayerSpec", "OpInfo", "build_op", "get_op", "list_ops", "make_divisible", "register_op"]
