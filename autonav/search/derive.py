"""Choosing α* by the search's own objective: every path, or an evolution, scored through the supernet (issue 25).

Algorithm 1 takes α* as the argmax of β (AN-Eq. 14). Measured on this world, that argmax was not even the
best of eight paths scored through the same supernet and policy by the D_V BC loss the β update descends,
and it flipped between runs on float rounding. SPOS (Guo et al. 2020) separates the two jobs instead: train
the shared weights (here the policy ω_π on uniform paths, AN-Eq. 13) and then *search* the trained
supernet, scoring candidate paths directly. Space S has 625 paths, so all of them can be scored; L has
4.8M, so an evolution searches it.

:class:`PathScorer` is the score (the D_V BC loss of one path, :func:`~autonav.search.bc_search.bc_validation_loss`),
cached, and persisted to a JSON file as it goes so that a killed scoring resumes. :func:`exhaustive` and
:func:`evolve` are the two search rules.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autonav.policy.demos import DemoSet
from autonav.search_space.spaces import count_architectures, enumerate_architectures, get_space, sample_architectures
from autonav.utils.checkpoint import atomic_write_json

Arch = tuple[int, ...]


@dataclass
class PathScorer:
    """D_V BC loss of a path through a frozen supernet and policy, each path scored once.

    ``key`` says what the scores are of (the checkpoint they came from, the demonstrations); a ``path``
    file with another key is ignored and rewritten.
    """

    score_fn: Callable[[Arch], float]
    path: Path | None = None
    key: dict[str, Any] = field(default_factory=dict)
    score_all: Callable[[Callable[[Arch], bool], Callable[[Arch, float], None]], object] | None = None
    """Optional: scores every path of the space at once, ``score_all(skip, record)`` (sharing prefixes,
    :func:`autonav.search.path_scores.score_every_path`); :func:`exhaustive` then uses it."""
    save_every: int = 10
    scores: dict[Arch, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.path is not None and self.path.is_file():
            try:
                stored = json.loads(self.path.read_text())
            except ValueError:
                stored = {}
            if stored.get("key") == self.key:
                self.scores = {tuple(a): float(v) for a, v in stored["scores"]}

    def __call__(self, arch: Sequence[int]) -> float:
        arch = tuple(int(i) for i in arch)
        if arch not in self.scores:
            self.record(arch, float(self.score_fn(arch)))
        return self.scores[arch]

    def record(self, arch: Arch, loss: float) -> None:
        """Keep one path's score (saved to ``path`` every ``save_every`` new scores)."""
        self.scores[tuple(arch)] = float(loss)
        if len(self.scores) % self.save_every == 0:
            self.save()

    def save(self) -> None:
        if self.path is not None:
            atomic_write_json(self.path, {"key": self.key, "scores": [[list(a), v] for a, v in self.scores.items()]})

    def best(self) -> tuple[Arch, float]:
        """The lowest-loss path scored so far (ties: the first in index order)."""
        arch = min(sorted(self.scores), key=lambda a: self.scores[a])
        return arch, self.scores[arch]


def exhaustive(scorer: PathScorer, space: str) -> tuple[Arch, float]:
    """Score every path of ``space``; the lowest D_V loss is α*."""
    total = count_architectures(space)
    if total > 100_000:
        raise ValueError(f"space {space} has {total} paths: too many to score each; use search.derive: evolution")
    if scorer.score_all is not None:
        scorer.score_all(lambda a: tuple(a) in scorer.scores, scorer.record)
    for arch in enumerate_architectures(space):  # with score_all: a check that nothing was left out
        scorer(arch)
    scorer.save()
    return scorer.best()


def evolve(scorer: PathScorer, space: str, population: int, generations: int, seed: int) -> tuple[Arch, float]:
    """SPOS's evolution over ``space``: keep the better half, refill with crossovers and mutations.

    The first generation is drawn uniformly; each later one keeps the ``population // 2`` lowest-loss paths
    seen and adds children, half by uniform crossover of two parents and half by mutating each layer of
    one parent with probability 1 / layers. Children already scored are redrawn (up to a limit), so each
    generation spends its budget on new paths.
    """
    sp = get_space(space)
    rng = np.random.default_rng([seed, 23])
    total = count_architectures(sp)
    current = sample_architectures(sp, min(population, total), rng)
    for arch in current:
        scorer(arch)
    for _ in range(generations - 1):
        ranked = sorted(scorer.scores, key=lambda a: (scorer.scores[a], a))
        parents = ranked[: max(2, population // 2)]
        children: list[Arch] = []
        tries = 0
        while len(children) < population - len(parents) and tries < 50 * population and len(scorer.scores) < total:
            tries += 1
            if len(children) % 2 == 0:
                a, b = (parents[i] for i in rng.choice(len(parents), 2, replace=False))
                child = tuple(x if rng.random() < 0.5 else y for x, y in zip(a, b))
            else:
                parent = parents[int(rng.integers(len(parents)))]
                child = tuple(int(rng.integers(n)) if rng.random() < 1.0 / sp.num_layers else g
                              for g, n in zip(parent, sp.num_choices))
            if child in scorer.scores or child in children:
                continue
            children.append(child)
        for child in children:
            scorer(child)
    scorer.save()
    return scorer.best()


def first_demos(demos: DemoSet, count: int) -> DemoSet:
    """The first ``count`` demonstrations (all for 0): a cheaper, fixed scoring set."""
    return demos if count <= 0 or count >= len(demos.demos) else demos.subset(list(range(count)))
