"""Search spaces: the SplitNet skeleton with a list of candidate op names per layer.

A space is data, not code: seven layer slots (channels and stride fixed by the skeleton) and, for each,
a tuple of registered op names. Adding a third space is one :func:`define_space` call with two lists.
Architectures are tuples of op indices over the slots they name: the *searchable* ones (more than one
candidate) and, in a fixed reference space such as R18 (:func:`define_reference_space`), its blocks.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from autonav.errors import ArchitectureError
from autonav.search_space.ops import LayerSpec, get_op

# SplitNet's shallow encoder (Table 1 baseline): (name, out channels, stride, kind).
# conv7x7/4 ->32, conv3x3 ->64, pool/2, conv3x3 ->128, pool/2, conv3x3 ->128, pool/2.
SKELETON: tuple[tuple[str, int, int, str], ...] = (
    ("conv1", 32, 4, "conv"),
    ("conv2", 64, 1, "conv"),
    ("pool1", 64, 2, "pool"),
    ("conv3", 128, 1, "conv"),
    ("pool2", 128, 2, "pool"),
    ("conv4", 128, 1, "conv"),
    ("pool3", 128, 2, "pool"),
)

S_CANDIDATES: tuple[str, ...] = ("conv1x1", "maxpool3x3", "conv3x3", "conv5x5", "conv7x7")
"""Auto-Navigator-S: the 4 conv positions are searched over these 5 ops; pools stay SplitNet's 2×2."""

L_CANDIDATES: tuple[str, ...] = (
    "maxpool3x3",
    "identity",
    "conv1x1",
    "sepconv3x3_e3",
    "sepconv3x3_e6",
    "sepconv5x5_e3",
    "sepconv5x5_e6",
    "sepconv7x7_e3",
    "sepconv7x7_e6",
)
"""Auto-Navigator-L: all 7 layers are searched over these 9 ops."""

R18_WIDTHS: tuple[int, int, int, int] = (32, 64, 128, 256)
"""Stage widths of R18: ResNet-18's 64-128-256-512 halved, to keep the reference cheap on CPUs."""

# ResNet-18's layout (torchvision's resnet18): conv7x7/2 stem, 3x3/2 max pool, then 4 stages of 2
# BasicBlocks, the first block of stages 2-4 with stride 2. (name, out channels, stride, op)
# The stem is the registry's conv7x7 (GroupNorm + ELU like every autonav stem), and the head is the
# encoder's flatten + linear (as for S and L) rather than ResNet's global average pool + fc.
R18_STEM: tuple[tuple[str, int, int, str], ...] = (
    ("stem", R18_WIDTHS[0], 2, "conv7x7"),
    ("pool", R18_WIDTHS[0], 2, "maxpool3x3"),
)
R18_BLOCKS: tuple[tuple[str, int, int, str], ...] = tuple(
    (f"res{stage + 1}{'ab'[block]}", width, 2 if stage > 0 and block == 0 else 1, "basic3")
    for stage, width in enumerate(R18_WIDTHS)
    for block in range(2)
)


@dataclass(frozen=True)
class Slot:
    """One layer of the skeleton: its channel/stride plan and the op names allowed there (index order)."""

    name: str
    out_channels: int
    stride: int
    candidates: tuple[str, ...]
    named: bool = False
    """Named by architectures despite a single candidate (R18's blocks), so arch strings list it."""

    @property
    def searchable(self) -> bool:
        """More than one candidate: a search chooses here."""
        return len(self.candidates) > 1

    @property
    def in_architecture(self) -> bool:
        """An architecture names this slot's op: searchable, or ``named``."""
        return self.searchable or self.named


@dataclass(frozen=True)
class SearchSpace:
    """A named list of slots; ``num_choices`` lists the candidate counts of the searchable ones."""

    name: str
    slots: tuple[Slot, ...]
    description: str = ""

    @property
    def searchable(self) -> list[int]:
        """Positions (in ``slots``) of the layers an architecture indexes (``Slot.in_architecture``)."""
        return [i for i, slot in enumerate(self.slots) if slot.in_architecture]

    @property
    def num_choices(self) -> list[int]:
        return [len(self.slots[i].candidates) for i in self.searchable]

    @property
    def num_layers(self) -> int:
        """Length of an architecture: the number of searchable layers."""
        return len(self.searchable)

    def candidates(self, layer: int) -> tuple[str, ...]:
        """Op names of searchable layer ``layer`` (0-based over searchable layers)."""
        return self.slots[self.searchable[layer]].candidates

    def layer_specs(self, in_channels: int) -> list[LayerSpec]:
        """Shape contract of every slot for an input with ``in_channels`` channels."""
        specs, cin = [], in_channels
        for slot in self.slots:
            specs.append(LayerSpec(cin, slot.out_channels, slot.stride))
            cin = slot.out_channels
        return specs

    def full_ops(self, ops: Sequence[str]) -> list[str]:
        """Op name of every slot, given the op names of the searchable ones (fixed slots filled in)."""
        chosen = iter(ops)
        return [next(chosen) if slot.in_architecture else slot.candidates[0] for slot in self.slots]

    def indices_of(self, ops: Sequence[str]) -> tuple[int, ...]:
        """Op names (searchable layers) -> op indices; raises ArchitectureError naming the bad layer."""
        if len(ops) != self.num_layers:
            raise ArchitectureError(f"ops: space {self.name} has {self.num_layers} searchable layers, got {len(ops)}")
        out = []
        for layer, name in enumerate(ops):
            try:
                canonical = get_op(name).name  # unknown name -> error listing all registered ops
            except ArchitectureError as err:
                raise ArchitectureError(f"ops[{layer}]: {err}") from None
            allowed = self.candidates(layer)
            if canonical not in allowed:
                raise ArchitectureError(
                    f"ops[{layer}]: op {canonical!r} is not a candidate of space {self.name} "
                    f"layer {self.slots[self.searchable[layer]].name} (allowed: {', '.join(allowed)})"
                )
            out.append(allowed.index(canonical))
        return tuple(out)

    def ops_of(self, indices: Sequence[int]) -> tuple[str, ...]:
        """Op indices -> op names; checks length and range."""
        check_indices(self, indices)
        return tuple(self.candidates(layer)[i] for layer, i in enumerate(indices))


_SPACES: dict[str, SearchSpace] = {}


def _register(space: SearchSpace) -> SearchSpace:
    if space.name in _SPACES:
        raise ValueError(f"search space {space.name!r} is already defined")
    if not space.name.isidentifier():
        raise ValueError(f"search space name {space.name!r} must be an identifier (it appears in arch strings)")
    for slot in space.slots:
        for op in slot.candidates:
            get_op(op)  # fail at definition time on a typo
    _SPACES[space.name] = space
    return space


def define_space(
    name: str, conv_candidates: Sequence[str], pool_candidates: Sequence[str], description: str = ""
) -> SearchSpace:
    """Register a space on the SplitNet skeleton: one candidate list for conv slots, one for pool slots."""
    slots = tuple(
        Slot(slot, channels, stride, tuple(conv_candidates if kind == "conv" else pool_candidates))
        for slot, channels, stride, kind in SKELETON
    )
    return _register(SearchSpace(name, slots, description))


def define_reference_space(
    name: str,
    stem: Sequence[tuple[str, int, int, str]],
    blocks: Sequence[tuple[str, int, int, str]],
    description: str = "",
) -> SearchSpace:
    """Register a fixed network as a space with exactly one architecture: ``(slot, channels, stride, op)``.

    The stem layers are fixed slots (like S's pools); the blocks are named by the architecture, so its
    string lists them (``R18:b3-b3-...``). Being a space, it goes wherever an architecture JSON goes
    (``build_encoder``, ``save_architecture``, ``autonav export``); the supernet refuses it.
    """
    slots = tuple(Slot(slot, channels, stride, (op,)) for slot, channels, stride, op in stem)
    slots += tuple(Slot(slot, channels, stride, (op,), named=True) for slot, channels, stride, op in blocks)
    return _register(SearchSpace(name, slots, description))


S = define_space("S", S_CANDIDATES, ("maxpool2x2",), "Auto-Navigator-S: 4 cells x 5 ops (5^4 = 625)")
L = define_space("L", L_CANDIDATES, L_CANDIDATES, "Auto-Navigator-L: 7 layers x 9 ops (9^7 = 4,782,969)")
R18 = define_reference_space(
    "R18", R18_STEM, R18_BLOCKS,
    "ResNet-18-style reference: the layout of ResNet-18 at half width (32-64-128-256), one architecture",
)


def list_spaces() -> list[str]:
    return sorted(_SPACES)


def get_space(space: str | SearchSpace) -> SearchSpace:
    """Look a space up by name; unknown names list the known ones."""
    if isinstance(space, SearchSpace):
        return space
    if space not in _SPACES:
        raise ArchitectureError(f"space: unknown search space {space!r} (known: {', '.join(list_spaces())})")
    return _SPACES[space]


def check_indices(space: SearchSpace, indices: Sequence[int]) -> tuple[int, ...]:
    """Validate an architecture given as op indices (length and range); returns it as a tuple of ints."""
    if len(indices) != space.num_layers:
        raise ArchitectureError(
            f"architecture for space {space.name} needs {space.num_layers} op indices, got {len(indices)}"
        )
    out = []
    for layer, (idx, n) in enumerate(zip(indices, space.num_choices)):
        if isinstance(idx, bool) or not isinstance(idx, (int, np.integer)) or not 0 <= int(idx) < n:
            raise ArchitectureError(f"architecture[{layer}]: op index {idx!r} not in [0, {n}) for space {space.name}")
        out.append(int(idx))
    return tuple(out)


def count_architectures(space: str | SearchSpace) -> int:
    """Number of distinct architectures: the product of the candidate counts."""
    return math.prod(get_space(space).num_choices)


def enumerate_architectures(space: str | SearchSpace) -> Iterator[tuple[int, ...]]:
    """All architectures in lexicographic index order (lazy; fine for S, 4.8M tuples for L)."""
    return itertools.product(*(range(n) for n in get_space(space).num_choices))


def sample_architectures(
    space: str | SearchSpace, num: int, rng: np.random.Generator | int, *, unique: bool = True
) -> list[tuple[int, ...]]:
    """``num`` architectures drawn uniformly (each layer independently) with a seeded generator."""
    sp = get_space(space)
    total = count_architectures(sp)
    if unique and num > total:
        raise ValueError(f"cannot draw {num} distinct architectures from space {sp.name} of size {total}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    out: list[tuple[int, ...]] = []
    seen: set[tuple[int, ...]] = set()
    while len(out) < num:
        arch = tuple(int(gen.integers(n)) for n in sp.num_choices)
        if unique and arch in seen:
            continue
        seen.add(arch)
        out.append(arch)
    return out
