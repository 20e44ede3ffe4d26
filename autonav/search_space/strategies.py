"""How a supernet forward picks and weights its paths: strategy objects, not methods on the cell.

A strategy turns the supernet's state (candidate counts, architecture logits β) into one
:class:`PathChoice` per searchable layer; :meth:`Supernet.forward_paths` runs exactly those candidates and
sums them with the given weights. The cell never knows which search algorithm is running (STYLE.md
item 8, avoid item 3), and a new estimator is a new class here. Strategies see the supernet only through
the :class:`SupernetLike` protocol, so this module sits below :mod:`~autonav.search_space.supernet`.

* ``FixedPath`` — one given op per layer; gradient reaches its weights.
* ``UniformPath`` — one op per layer drawn uniformly (SPOS, AN-Eq. 10 and AN-Eq. 13); gradient reaches its weights.
* ``TwoPath`` — two ops drawn from softmax(β) without replacement, mixed by the softmax of their two
  logits (the paper, AN-Eq. 11 with N = 2); gradient reaches their weights and exactly those two logits.
* ``FullMixture`` — all N ops mixed by softmax(β) (DARTS); gradient reaches all weights and all of β.
* ``ProxylessBinaryGate`` — two ops drawn as in ``TwoPath``, the forward value is one gated op;
  gradient reaches the two drawn logits.

``TwoPath`` is the paper's two-path relaxation: the *forward* value is the softmax-weighted mix of the two
drawn outputs. It is not ProxylessNAS's binary gate, whose forward value is a single path and which puts
the softmax only in the backward pass (a straight-through estimator); that one is offered as
``ProxylessBinaryGate`` for comparison.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from autonav.search_space.encoder import EncoderOutput
from autonav.search_space.spaces import SearchSpace, check_indices


@dataclass(frozen=True)
class PathChoice:
    """The candidates one layer runs and, unless it is a single path, their weights (a 1-D tensor).

    ``normalized`` promises that the weights sum to one (true of every strategy here), which lets the
    layer keep fewer tensors for backward (see :class:`~autonav.search_space.supernet.MixedLayer`).
    """

    indices: tuple[int, ...]
    weights: Tensor | None = None
    normalized: bool = True

    def __post_init__(self) -> None:
        if not self.indices:
            raise ValueError("a PathChoice needs at least one candidate index")
        if self.weights is None and len(self.indices) != 1:
            raise ValueError("several paths need weights")
        if self.weights is not None and tuple(self.weights.shape) != (len(self.indices),):
            raise ValueError(f"weights of shape {tuple(self.weights.shape)} for {len(self.indices)} paths")


class SupernetLike(Protocol):
    """What a strategy needs of a supernet (:class:`~autonav.search_space.supernet.Supernet` is one).

    Its space (for index checks), the candidate count per searchable layer, the logits β (one vector per
    searchable layer) and a forward over the chosen paths; the strategies import nothing above this.
    """

    @property
    def space(self) -> SearchSpace: ...

    @property
    def num_choices(self) -> list[int]: ...

    @property
    def arch_logits(self) -> Iterable[Tensor]: ...

    def forward_paths(self, x: Tensor, paths: Sequence[PathChoice]) -> EncoderOutput: ...


def _generator(seed: int | None, generator: torch.Generator | None) -> torch.Generator:
    """A CPU generator: the one given, or a fresh one seeded with ``seed`` (or from torch's seed)."""
    if generator is not None:
        return generator
    gen = torch.Generator()
    gen.manual_seed(seed if seed is not None else int(torch.seed()))
    return gen


class SamplingStrategy(ABC):
    """Base class: ``sample(supernet)`` -> one PathChoice per searchable layer."""

    @abstractmethod
    def sample(self, supernet: SupernetLike) -> list[PathChoice]:
        """Choose (and weight) the paths of one forward pass."""

    def __call__(self, supernet: SupernetLike, x: Tensor) -> EncoderOutput:
        """Sample, then run the supernet on those paths; ``last_paths`` keeps what was drawn (for logs)."""
        self.last_paths = self.sample(supernet)
        return supernet.forward_paths(x, self.last_paths)


class FixedPath(SamplingStrategy):
    """Mode 1: always the same single path (evaluating one architecture inside the supernet)."""

    def __init__(self, arch: Sequence[int]) -> None:
        self.arch = tuple(int(i) for i in arch)

    def sample(self, supernet: SupernetLike) -> list[PathChoice]:
        return [PathChoice((i,)) for i in check_indices(supernet.space, self.arch)]


class UniformPath(SamplingStrategy):
    """Mode 2: SPOS — one op per layer drawn uniformly, ``α_i ~ U`` (AN-Eq. 10 for ω_f, AN-Eq. 13 for ω_π)."""

    def __init__(self, seed: int | None = None, generator: torch.Generator | None = None) -> None:
        self.generator = _generator(seed, generator)

    def sample(self, supernet: SupernetLike) -> list[PathChoice]:
        return [
            PathChoice((int(torch.randint(n, (1,), generator=self.generator).item()),)) for n in supernet.num_choices
        ]


class TwoPath(SamplingStrategy):
    """Mode 3: the paper's path sampling (Sec. 3.3) — AN-Eq. 11 restricted to paths drawn from softmax(β).

    Per layer, ``num_paths`` (2 in the paper) distinct ops are drawn from the multinomial softmax(β), and
    the layer outputs ``Σ_k softmax(β_drawn)_k · g_k(x)`` (AN-Eq. 11 with N = 2). Only the drawn logits enter
    the graph, so ``∂L/∂β`` is non-zero for exactly those two entries; undrawn ops are not run at all,
    which is where the memory saving over DARTS (N paths) comes from.
    """

    def __init__(
        self, seed: int | None = None, generator: torch.Generator | None = None, num_paths: int = 2
    ) -> None:
        if num_paths < 1:
            raise ValueError(f"num_paths must be >= 1, got {num_paths}")
        self.generator = _generator(seed, generator)
        self.num_paths = num_paths

    def sample(self, supernet: SupernetLike) -> list[PathChoice]:
        choices = []
        for logits in supernet.arch_logits:
            probs = torch.softmax(logits.detach().float().cpu(), dim=0)
            k = min(self.num_paths, logits.numel())
            drawn = torch.multinomial(probs, k, replacement=False, generator=self.generator)
            weights = torch.softmax(logits[drawn.to(logits.device)], dim=0)  # AN-Eq. 11, N = 2
            choices.append(PathChoice(tuple(int(i) for i in drawn), weights))
        return choices


class FullMixture(SamplingStrategy):
    """Mode 4: DARTS — every candidate runs, weighted by softmax(β) (AN-Eq. 11 over all N ops)."""

    def sample(self, supernet: SupernetLike) -> list[PathChoice]:
        return [
            PathChoice(tuple(range(logits.numel())), torch.softmax(logits, dim=0)) for logits in supernet.arch_logits
        ]


class ProxylessBinaryGate(SamplingStrategy):
    """ProxylessNAS's estimator, for comparison: the forward value is one path, the softmax only in backward.

    Two ops are drawn from softmax(β) without replacement (ProxylessNAS's two-path trick), one of them is
    gated on with probability ``p = softmax(β_drawn)``, and the gate ``g = onehot + p - stopgrad(p)`` has
    the value of a hard one-hot but the gradient ``∂L/∂β_i = Σ_j <∂L/∂m, g_j(x)> p_j (δ_ij - p_i)``.
    Both drawn ops run forward, because that gradient needs both outputs.
    """

    def __init__(self, seed: int | None = None, generator: torch.Generator | None = None) -> None:
        self.generator = _generator(seed, generator)

    def sample(self, supernet: SupernetLike) -> list[PathChoice]:
        choices = []
        for logits in supernet.arch_logits:
            probs = torch.softmax(logits.detach().float().cpu(), dim=0)
            drawn = torch.multinomial(probs, min(2, logits.numel()), replacement=False, generator=self.generator)
            p = torch.softmax(logits[drawn.to(logits.device)], dim=0)
            active = int(torch.multinomial(p.detach().float().cpu(), 1, generator=self.generator).item())
            hard = torch.zeros_like(p)
            hard[active] = 1.0
            choices.append(PathChoice(tuple(int(i) for i in drawn), hard + (p - p.detach())))
        return choices


def fair_paths(num_choices: Sequence[int], generator: torch.Generator) -> list[list[int]]:
    """FairNAS's strict fairness (Chu et al. 2021): ``max(num_choices)`` single paths per step such that each
    layer's candidates are each drawn exactly once (a layer with fewer candidates repeats a random
    permutation's start), from one independent permutation per layer.

    Trained on all of them before one optimiser step, every candidate of every layer gets one gradient per
    step, which uniform sampling (SPOS) only gives in expectation.
    """
    width = max(num_choices)
    columns = []
    for n in num_choices:
        perm = torch.randperm(n, generator=generator).tolist()
        columns.append([perm[k % n] for k in range(width)])
    return [[column[k] for column in columns] for k in range(width)]
