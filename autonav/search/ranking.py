"""Does the supernet order encoders as standalone training does? The statistics of the ranking study (issue 25).

A weight-sharing search is only as good as the order its supernet puts architectures in: if that order is
not the order that training each architecture alone gives, the argmax of β is a draw. This module holds the
torch-free parts of the study that measures it (`autonav rank`, :mod:`autonav.studies.ranking`):

* the architectures to rank: a fixed-seed uniform sample of the space plus named points (SplitNet, the
  extremes, each search's α*), :func:`study_architectures`;
* rank agreement between two scorings of the same architectures: Kendall τ-b and Spearman ρ (scipy's),
  with percentile-bootstrap 95% CIs over architectures (:func:`bootstrap_ci`), and the top-k overlap;
* a paired difference of per-episode scores with its 95% CI (:func:`paired_difference`).

Every score here is oriented so that **higher is better** before it is compared: a loss enters as its
negative, so τ > 0 always means "the two scorings agree".
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from autonav.errors import ArchitectureError
from autonav.search_space.spaces import count_architectures, get_space, sample_architectures

Statistic = Callable[[np.ndarray, np.ndarray], float]


def _constant(*scores: np.ndarray) -> bool:
    return any(np.all(s == s[0]) for s in scores)


def kendall_tau(x: Sequence[float], y: Sequence[float]) -> float:
    """Kendall's τ-b of two scorings (ties counted as neither concordant nor discordant); NaN if one is constant."""
    a, b = np.asarray(x, float), np.asarray(y, float)
    return float("nan") if _constant(a, b) else float(stats.kendalltau(a, b).statistic)


def spearman_rho(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's ρ: the Pearson correlation of the ranks (average ranks for ties); NaN if one is constant."""
    a, b = np.asarray(x, float), np.asarray(y, float)
    return float("nan") if _constant(a, b) else float(stats.spearmanr(a, b).statistic)


def bootstrap_ci(x: Sequence[float], y: Sequence[float], statistic: Statistic, *, resamples: int = 2000,
                 seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile-bootstrap CI of ``statistic(x, y)``, resampling the architectures (pairs) with replacement.

    scipy's ``bootstrap(paired=True)``; the percentile method, since BCa's jackknife is unstable for rank
    statistics on a few dozen points. A resample whose statistic is undefined (all one architecture) is dropped.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) != len(y) or len(x) < 3:
        raise ValueError(f"bootstrap_ci: need two scorings of the same >= 3 items, got {len(x)} and {len(y)}")

    def safe(a: np.ndarray, b: np.ndarray) -> float:
        value = statistic(a, b)
        return value if np.isfinite(value) else np.nan

    with np.errstate(invalid="ignore", divide="ignore"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # constant resamples: scipy warns and returns nan, which we drop
            result = stats.bootstrap((x, y), safe, paired=True, vectorized=False, n_resamples=resamples,
                                     confidence_level=level, method="percentile",
                                     random_state=np.random.default_rng(seed))
    dist = result.bootstrap_distribution
    dist = dist[np.isfinite(dist)]
    if dist.size == 0:  # a constant scoring: no order to agree on
        return float("nan"), float("nan")
    alpha = (1.0 - level) / 2.0
    return float(np.quantile(dist, alpha)), float(np.quantile(dist, 1.0 - alpha))


def top_k_overlap(x: Sequence[float], y: Sequence[float], k: int) -> int:
    """How many of the ``k`` best items by ``x`` are also among the ``k`` best by ``y`` (higher is better)."""
    if not 1 <= k <= len(x):
        raise ValueError(f"top_k_overlap: k = {k} outside [1, {len(x)}]")
    best_x = set(np.argsort(-np.asarray(x, float), kind="stable")[:k].tolist())
    best_y = set(np.argsort(-np.asarray(y, float), kind="stable")[:k].tolist())
    return len(best_x & best_y)


def rank_of(scores: Sequence[float], index: int) -> int:
    """1-based rank of item ``index`` among ``scores`` (higher is better; ties share the better rank)."""
    return 1 + int(sum(s > scores[index] for s in scores))


@dataclass(frozen=True)
class Agreement:
    """Kendall τ and Spearman ρ of two scorings, each with its bootstrap 95% CI, and the top-5 overlap."""

    tau: float
    tau_ci: tuple[float, float]
    rho: float
    rho_ci: tuple[float, float]
    top5: int
    n: int

    def to_dict(self) -> dict[str, object]:
        return {"kendall_tau": self.tau, "kendall_tau_ci95": list(self.tau_ci), "spearman_rho": self.rho,
                "spearman_rho_ci95": list(self.rho_ci), "top5_overlap": self.top5, "n": self.n}


def agreement(x: Sequence[float], y: Sequence[float], *, resamples: int = 2000, seed: int = 0) -> Agreement:
    """How far two higher-is-better scorings of the same architectures agree (τ, ρ, their CIs, top-5)."""
    return Agreement(kendall_tau(x, y), bootstrap_ci(x, y, kendall_tau, resamples=resamples, seed=seed),
                     spearman_rho(x, y), bootstrap_ci(x, y, spearman_rho, resamples=resamples, seed=seed),
                     top_k_overlap(x, y, min(5, len(x))), len(x))


def paired_difference(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """Mean of ``a - b`` over paired episodes, with its Student-t 95% CI (``low``, ``high``) and ``n``."""
    d = np.asarray(a, float) - np.asarray(b, float)
    if d.size != len(b) or d.size < 2:
        raise ValueError(f"paired_difference: need >= 2 paired values, got {len(a)} and {len(b)}")
    half = float(stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size))
    mean = float(d.mean())
    return {"mean": mean, "ci95": half, "low": mean - half, "high": mean + half, "n": int(d.size)}


# -- which architectures -----------------------------------------------------------------------------------
def extreme_architectures(space: str) -> list[tuple[int, ...]]:
    """The space's two corners: the first candidate at every layer and the last (S: c1-c1-c1-c1, c7-c7-c7-c7)."""
    choices = get_space(space).num_choices
    return [tuple(0 for _ in choices), tuple(n - 1 for n in choices)]


def study_architectures(space: str, num_random: int, seed: int, named: Sequence[tuple[int, ...]] = ()
                        ) -> list[tuple[int, ...]]:
    """The named architectures first (in order, duplicates dropped), then ``num_random`` distinct uniform draws
    (seeded by ``seed``) that are not among them.

    ``num_random`` counts the random architectures alone, so a draw that equals a named one is replaced by
    the next draw: the sample stays uniform over the rest of the space.
    """
    sp = get_space(space)
    total = count_architectures(sp)
    out: list[tuple[int, ...]] = []
    for arch in named:
        if len(arch) != sp.num_layers or any(not 0 <= i < n for i, n in zip(arch, sp.num_choices)):
            raise ArchitectureError(f"architecture {arch} is not a point of space {space}")
        if tuple(arch) not in out:
            out.append(tuple(arch))
    if num_random < 0 or num_random + len(out) > total:
        raise ArchitectureError(f"--archs {num_random}: space {space} holds {total} architectures, "
                                f"{len(out)} of them named; at most {total - len(out)} random ones fit")
    rng = np.random.default_rng(seed)
    drawn: list[tuple[int, ...]] = []
    while len(drawn) < num_random:
        arch = sample_architectures(sp, 1, rng)[0]
        if arch not in out and arch not in drawn:
            drawn.append(arch)
    return out + drawn
