"""The ranking study's statistics, its architecture sample and the path-scoring derive rules (issue 25)."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.errors import ArchitectureError
from autonav.search.derive import PathScorer, evolve, exhaustive
from autonav.search.ranking import (
    agreement,
    bootstrap_ci,
    extreme_architectures,
    kendall_tau,
    paired_difference,
    rank_of,
    spearman_rho,
    study_architectures,
    top_k_overlap,
)
from autonav.search_space.spaces import count_architectures, enumerate_architectures


def test_tau_and_rho_equal_hand_computed_values() -> None:
    # one discordant pair of six: tau = (5 - 1) / 6; rank differences 0, 1, -1, 0: rho = 1 - 6*2 / (4*15)
    assert kendall_tau([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(4 / 6)
    assert spearman_rho([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    assert kendall_tau([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    # tau-b with a tie in x: pairs (1,2) tied in x; concordant 5, discordant 0, n0 = 6, n1 = 1
    assert kendall_tau([1, 1, 2, 3], [1, 2, 3, 4]) == pytest.approx(5 / np.sqrt(5 * 6))


@pytest.mark.slow
def test_bootstrap_ci_covers_the_population_tau_about_95_percent_of_the_time() -> None:
    # bivariate normal with r = 0.6: the population Kendall tau is (2 / pi) arcsin(r)
    r = 0.6
    true_tau = 2 / np.pi * np.arcsin(r)
    rng = np.random.default_rng(0)
    covered, trials = 0, 60
    for k in range(trials):
        x = rng.standard_normal(30)
        y = r * x + np.sqrt(1 - r * r) * rng.standard_normal(30)
        low, high = bootstrap_ci(x, y, kendall_tau, resamples=400, seed=k)
        assert low <= kendall_tau(x, y) <= high
        covered += low <= true_tau <= high
    assert 0.83 <= covered / trials <= 1.0, covered


def test_top_k_overlap_rank_and_paired_difference() -> None:
    assert top_k_overlap([5, 4, 3, 2, 1], [5, 4, 3, 2, 1], 3) == 3
    assert top_k_overlap([5, 4, 3, 2, 1], [1, 2, 3, 4, 5], 2) == 0
    assert rank_of([0.3, 0.9, 0.5], 0) == 3 and rank_of([0.3, 0.9, 0.5], 1) == 1
    d = paired_difference([1.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 0.0])
    assert d["mean"] == pytest.approx(0.5) and d["n"] == 4
    assert d["low"] < 0.5 < d["high"]
    stats = agreement([1, 2, 3, 4, 5, 6], [1, 2, 3, 4, 6, 5], resamples=200)
    assert stats.tau == pytest.approx(13 / 15) and stats.top5 == 5  # the swap is inside the top 5
    assert agreement([1, 2, 3, 4, 5, 6], [6, 2, 3, 4, 5, 1], resamples=50).top5 == 4


def test_study_architectures_put_named_first_then_distinct_uniform_draws() -> None:
    splitnet = (4, 2, 2, 2)
    archs = study_architectures("S", 24, 0, [splitnet, *extreme_architectures("S"), splitnet])
    assert archs[:3] == [splitnet, (0, 0, 0, 0), (4, 4, 4, 4)]
    assert len(archs) == 27 and len(set(archs)) == 27
    assert archs == study_architectures("S", 24, 0, [splitnet, *extreme_architectures("S")])  # seeded


def test_study_architectures_refuse_another_space_and_too_many() -> None:
    with pytest.raises(ArchitectureError, match="not a point of space S"):
        study_architectures("S", 2, 0, [(0, 0, 0, 0, 0, 0, 0)])  # an L architecture
    with pytest.raises(ArchitectureError, match="holds 625 architectures"):
        study_architectures("S", 625, 0, [(0, 0, 0, 0)])
    assert len(study_architectures("S", 624, 0, [(0, 0, 0, 0)])) == 625


def _bowl(arch: tuple[int, ...]) -> float:
    """A score with one known minimum at (1, 3, 0, 2)."""
    return float(sum((a - b) ** 2 for a, b in zip(arch, (1, 3, 0, 2))))


def test_exhaustive_scores_every_path_once_and_finds_the_minimum(tmp_path) -> None:
    calls: list[tuple[int, ...]] = []
    scorer = PathScorer(lambda a: calls.append(a) or _bowl(a), tmp_path / "scores.json", {"k": 1})
    best, loss = exhaustive(scorer, "S")
    assert best == (1, 3, 0, 2) and loss == 0.0
    assert len(calls) == count_architectures("S") == len(set(calls))
    # resumes from the file: nothing is scored again; another key starts over
    again = PathScorer(lambda a: pytest.fail("scored twice"), tmp_path / "scores.json", {"k": 1})
    assert exhaustive(again, "S") == (best, loss)
    assert PathScorer(_bowl, tmp_path / "scores.json", {"k": 2}).scores == {}


def test_evolution_finds_the_minimum_of_a_smooth_score_with_a_fraction_of_the_paths() -> None:
    scorer = PathScorer(_bowl)
    best, loss = evolve(scorer, "S", population=16, generations=8, seed=0)
    assert best == (1, 3, 0, 2) and loss == 0.0
    assert len(scorer.scores) < count_architectures("S") // 3
    assert set(scorer.scores) <= set(enumerate_architectures("S"))


def _tiny_demos(count: int = 3, size: int = 32, seed: int = 0):
    from autonav.policy.bc import Demonstration
    from autonav.policy.demos import DemoSet

    rng = np.random.default_rng(seed)
    demos = []
    for k in range(count):
        length = int(rng.integers(5, 12))
        demos.append(Demonstration(observation=rng.random((length, size, size, 4)).astype(np.float16),
                                   goal=rng.standard_normal((length, 2)).astype(np.float32),
                                   action=rng.integers(0, 3, length), label=rng.integers(0, 3, length)))
    return DemoSet(demos, np.arange(count))


@pytest.mark.parametrize("feature_source,few_shot", [("projection", False), ("map", False), ("map", True)])
def test_prefix_sharing_scores_equal_scoring_each_path_alone(feature_source: str, few_shot: bool) -> None:
    import torch

    from autonav.policy.recurrent import POINTGOAL_DIM, RecurrentPolicy
    from autonav.search.bc_search import bc_validation_loss, policy_input_dim
    from autonav.search.path_scores import score_every_path
    from autonav.search_space.supernet import build_supernet

    torch.manual_seed(0)
    supernet = build_supernet("S", 4, 16, 32, few_shot=few_shot)
    supernet.eval()
    policy = RecurrentPolicy(policy_input_dim(supernet, feature_source), POINTGOAL_DIM, 3, 8)
    demos = _tiny_demos()
    wanted = {(4, 2, 2, 2), (0, 1, 3, 4), (2, 0, 0, 1)}
    scores = score_every_path(supernet, policy, demos, 4, 2, feature_source, skip=lambda a: a not in wanted)
    assert set(scores) == wanted
    for arch in wanted:
        alone = bc_validation_loss(supernet, policy, arch, demos, 4, 2, feature_source)[0]
        assert scores[arch] == pytest.approx(alone, abs=1e-6)


def test_seed_noise_compares_a_second_seed_with_the_spread_of_the_sample(tmp_path) -> None:
    import json

    from autonav.search_space import Architecture
    from autonav.studies.ranking import RankOptions, arch_slug, seed_noise

    archs = [Architecture.from_indices("S", a, 4, 32) for a in ((4, 2, 2, 2), (0, 0, 0, 0), (4, 4, 4, 4))]
    for arch, nll in zip(archs[:2], (0.50, 0.60)):
        folder = tmp_path / "archs" / arch_slug(arch) / "seed1"
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps({"heldout_nll": nll + 0.01, "spl_mean": 0.5}))
    rows = [{"arch": a.to_string(), "nll": n, "spl": s} for a, n, s in zip(archs, (0.50, 0.60, 0.70), (0.6, 0.5, 0.4))]
    noise = seed_noise(RankOptions(config=tmp_path / "c.yaml", out=tmp_path, noise_archs=2), archs, rows)
    assert noise["nll_seed_abs_diff"] == pytest.approx(0.01)
    assert noise["nll_sample_sd"] == pytest.approx(0.1)
    assert noise["spl_seed_abs_diff"] == pytest.approx(0.05) and len(noise["archs"]) == 2
