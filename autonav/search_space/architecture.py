"""An architecture of a search space as a plain value, its one-line string form, and the validators.

No torch: an :class:`Architecture` is names and numbers, checked against the op registry and the spaces
(both torch-free). Building it is :func:`~autonav.search_space.encoder.build_encoder` or
:meth:`Supernet.extract <autonav.search_space.supernet.Supernet.extract>`; its JSON file (with params / MACs
measured on the built encoder) is :mod:`autonav.search_space.record`.

The compact string (timm / AutoDL style) is ``<space>:<op>-<op>-...`` with each op's short code, e.g.
SplitNet's baseline ``S:c7-c3-c3-c3``; :meth:`Architecture.from_string` also accepts full op names.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from autonav.errors import ArchitectureError
from autonav.search_space.ops import get_op
from autonav.search_space.spaces import R18, get_space

MIN_IMAGE_SIZE = 32
"""Smallest side at which every layer of both spaces keeps at least one pixel (the paper uses 64–256)."""
MAX_IMAGE_SIZE = 512

BASELINE_OPS: tuple[str, ...] = ("conv7x7", "conv3x3", "conv3x3", "conv3x3")
"""SplitNet's shallow encoder as a member of space S (the pools are S's fixed 2×2 max pools)."""

PAPER_IMAGE_SIZE = 256


# ---------------------------------------------------------------------------------------------------------
# Validators (shared by the encoder and the supernet, which take the same fields)


def image_size_pair(value: object, field: str = "image_size") -> tuple[int, int]:
    """``64`` or ``[64, 48]`` -> ``(64, 64)`` / ``(64, 48)``; raises ArchitectureError naming ``field``."""
    items = list(value) if isinstance(value, (list, tuple)) else [value, value]
    if len(items) != 2 or any(isinstance(v, bool) or not isinstance(v, int) for v in items):
        raise ArchitectureError(f"{field}: expected an integer or [height, width], got {value!r}")
    if not all(MIN_IMAGE_SIZE <= v <= MAX_IMAGE_SIZE for v in items):
        raise ArchitectureError(f"{field}: sides must be in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}], got {value!r}")
    return (items[0], items[1])


def check_channels(value: object, field: str = "in_channels") -> int:
    """Input channels must be a positive integer (1 depth, 3 RGB, 4 RGB-D; more for extra sensors)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 64:
        raise ArchitectureError(f"{field}: expected an integer in [1, 64] (1 depth, 3 RGB, 4 RGB-D), got {value!r}")
    return value


def check_feature_dim(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ArchitectureError(f"feature_dim: expected a positive integer, got {value!r}")
    return value


# ---------------------------------------------------------------------------------------------------------
# Architecture


@dataclass(frozen=True)
class Architecture:
    """One architecture: space name, op name per searchable layer, input channels and size (h, w).

    ``beta`` holds the search's logits per layer when there are any; ``provenance`` free-form plain data
    (config, seed, git commit). Constructing one validates it, so an invalid Architecture never exists.
    """

    space: str
    ops: tuple[str, ...]
    in_channels: int
    image_size: tuple[int, int]
    beta: tuple[tuple[float, ...], ...] | None = None
    provenance: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        space = get_space(self.space)
        if isinstance(self.ops, str) or not isinstance(self.ops, Sequence):
            raise ArchitectureError(f"ops: expected a list of op names, got {self.ops!r}")
        if not all(isinstance(op, str) for op in self.ops):
            raise ArchitectureError(f"ops: expected op names (strings), got {list(self.ops)!r}")
        space.indices_of(self.ops)
        object.__setattr__(self, "ops", tuple(get_op(op).name for op in self.ops))
        object.__setattr__(self, "in_channels", check_channels(self.in_channels))
        object.__setattr__(self, "image_size", image_size_pair(self.image_size))
        if self.beta is not None:
            object.__setattr__(self, "beta", _check_beta(self.beta, space.num_choices))

    @property
    def indices(self) -> tuple[int, ...]:
        """Op index per searchable layer (what ``Supernet.forward`` takes)."""
        return get_space(self.space).indices_of(self.ops)

    @classmethod
    def from_indices(
        cls, space: str, indices: Sequence[int], in_channels: int, image_size: int | tuple[int, int]
    ) -> Architecture:
        return cls(space, get_space(space).ops_of(indices), in_channels, image_size)  # type: ignore[arg-type]

    def to_string(self) -> str:
        """Compact one-line form for logs, e.g. ``S:c7-c3-c3-c3``."""
        return f"{self.space}:" + "-".join(get_op(op).short for op in self.ops)

    @classmethod
    def from_string(cls, text: str, in_channels: int, image_size: int | tuple[int, int]) -> Architecture:
        """Inverse of :meth:`to_string` (short codes or full op names, separated by ``-``)."""
        space, sep, body = text.strip().partition(":")
        if not sep or not body:
            raise ArchitectureError(f"arch string {text!r}: expected '<space>:<op>-<op>-...', e.g. 'S:c7-c3-c3-c3'")
        return cls(space, tuple(body.split("-")), in_channels, image_size)  # type: ignore[arg-type]

    def probabilities(self) -> tuple[tuple[float, ...], ...] | None:
        """softmax(β) per layer (AN-Eq. 11's weights), or None without β."""
        if self.beta is None:
            return None
        return tuple(_softmax(b) for b in self.beta)

    def __str__(self) -> str:
        return self.to_string()


def baseline_architecture(in_channels: int, image_size: int | tuple[int, int] = PAPER_IMAGE_SIZE) -> Architecture:
    """SplitNet's shallow encoder, [conv7x7, conv3x3, conv3x3, conv3x3] in space S (Table 1 baseline).

    Built with "same" padding (3 on the 7×7/4 stem, 1 on the 3×3s), ``bias=True`` and 2×2/2 max pools, at
    256×256 RGB it has 245,376 params (0.25M) and, by ``FlopCounterMode``, 416,022,528 FLOPs = 208,011,264
    MACs; adding the 557,056 bias adds gives 208,568,320, Table 1's "208.57M" (the paper counts as thop
    does). Padding 2 on the stem gives the same map at 256 but breaks shape agreement at other sizes.
    """
    return Architecture("S", BASELINE_OPS, in_channels, image_size)  # type: ignore[arg-type]


def resnet18_architecture(in_channels: int, image_size: int | tuple[int, int] = PAPER_IMAGE_SIZE) -> Architecture:
    """ResNet-18-style reference: the layout of ResNet-18 at half width, space R18 (``R18:b3-b3-...``).

    Stem conv7x7/2 + max pool 3x3/2, then 8 BasicBlocks in 4 stages of widths 32-64-128-256 (ResNet-18
    proper: 64-128-256-512); the topological-memory agent's F_vis / F_CNN (seed §3.3) use ResNet-18.
    """
    ops = tuple(R18.slots[i].candidates[0] for i in R18.searchable)
    return Architecture(R18.name, ops, in_channels, image_size)


REFERENCE_ARCHITECTURES: dict[str, Callable[[int, int | tuple[int, int]], Architecture]] = {
    "resnet18": resnet18_architecture,
    "splitnet": baseline_architecture,
}
"""Hand-designed encoders to compare searched ones with, by name (``autonav export --reference``)."""


def reference_architecture(
    name: str, in_channels: int, image_size: int | tuple[int, int] = PAPER_IMAGE_SIZE
) -> Architecture:
    """A reference encoder by name (``resnet18``, ``splitnet``); unknown names list the known ones."""
    if name not in REFERENCE_ARCHITECTURES:
        known = ", ".join(sorted(REFERENCE_ARCHITECTURES))
        raise ArchitectureError(f"reference: unknown reference architecture {name!r} (known: {known})")
    return REFERENCE_ARCHITECTURES[name](in_channels, image_size)


def _softmax(values: Sequence[float]) -> tuple[float, ...]:
    top = max(values)
    exps = [math.exp(v - top) for v in values]
    total = sum(exps)
    return tuple(e / total for e in exps)


def _check_beta(beta: object, num_choices: list[int]) -> tuple[tuple[float, ...], ...]:
    if not isinstance(beta, (list, tuple)) or len(beta) != len(num_choices):
        raise ArchitectureError(f"beta: expected {len(num_choices)} logit vectors, got {beta!r:.80}")
    out = []
    for layer, (row, n) in enumerate(zip(beta, num_choices)):
        ok = isinstance(row, (list, tuple)) and len(row) == n
        ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in row)
        if not ok:
            raise ArchitectureError(f"beta[{layer}]: expected {n} finite numbers, got {row!r:.80}")
        out.append(tuple(float(v) for v in row))
    return tuple(out)


__all__ = [
    "MAX_IMAGE_SIZE",
    "MIN_IMAGE_SIZE",
    "REFERENCE_ARCHITECTURES",
    "Architecture",
    "baseline_architecture",
    "check_channels",
    "check_feature_dim",
    "image_size_pair",
    "reference_architecture",
    "resnet18_architecture",
]
