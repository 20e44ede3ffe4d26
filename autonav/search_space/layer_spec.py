"""The shape contract of one layer, shared by the op registry and the torch building blocks (no torch here).

Every candidate of a layer maps ``in_channels`` to ``out_channels`` at ``stride``; GroupNorm(8) follows every
conv, so output and expanded widths are kept multiples of :data:`GN_GROUPS`.
"""

from __future__ import annotations

from dataclasses import dataclass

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


def make_divisible(value: float, divisor: int = GN_GROUPS) -> int:
    """Round channels to a multiple of ``divisor`` without going 10% below (timm's ``make_divisible``).

    Needed because GroupNorm(8) must divide the expanded width: with an RGB stem ``3 * 3 = 9`` channels
    would not split into 8 groups (9 -> 16, 18 -> 24, 12 -> 16, 24 -> 24; 32+ are already multiples).
    """
    rounded = max(divisor, int(value + divisor / 2) // divisor * divisor)
    if rounded < 0.9 * value:
        rounded += divisor
    return rounded


__all__ = ["GN_GROUPS", "LayerSpec", "make_divisible"]
