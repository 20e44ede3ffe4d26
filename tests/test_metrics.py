"""Metrics on hand-made trajectories: every expected value is worked out by hand in the comments."""

from __future__ import annotations

import math

import pytest

from autonav.metrics import EpisodeMetrics, MetricTracker, aggregate, aggregate_by, format_summary, mean_ci95, soft_spl, spl


def _walk(points: list[tuple[float, float]], distances: list[float], collisions: list[bool] | None = None) -> MetricTracker:
    tracker = MetricTracker()
    tracker.reset("7", "procgen/80000", points[0], distances[0], difficulty="medium")
    collisions = collisions or [False] * (len(points) - 1)
    for xy, d, c in zip(points[1:], distances[1:], collisions):
        tracker.step(xy, d, c)
    return tracker


def test_spl_straight_success_is_one() -> None:
    # Straight to a goal 3 m away, stopping 0.1 m short: p = 2.9 < l = 3 -> SPL = 3 / max(2.9, 3) = 1.
    t = _walk([(0, 0), (1, 0), (2, 0), (2.9, 0)], [3.0, 2.0, 1.0, 0.1])
    t.mark_success(True)
    m = t.result()
    assert m.path_length == pytest.approx(2.9)
    assert m.spl == pytest.approx(1.0)
    assert m.soft_spl == pytest.approx((1 - 0.1 / 3.0) * 1.0)
    assert m.steps == 3 and m.distance_to_goal == pytest.approx(0.1)


def test_spl_detour() -> None:
    # Detour (0,0)->(0,1)->(3,1)->(3,0): p = 1 + 3 + 1 = 5, l = 3 -> SPL = 3/5 = 0.6; d_T = 0 -> SoftSPL = 0.6.
    t = _walk([(0, 0), (0, 1), (3, 1), (3, 0)], [3.0, 3.2, 1.0, 0.0], [False, True, True])
    t.mark_success(True)
    m = t.result()
    assert m.path_length == pytest.approx(5.0)
    assert m.spl == pytest.approx(0.6)
    assert m.soft_spl == pytest.approx(0.6)
    assert m.collisions == 2


def test_failure_gets_soft_credit_only() -> None:
    # Fails 2.2 m from a goal 3 m away after walking 2 m: SPL = 0; SoftSPL = (1 - 2.2/3) * 3/max(2, 3) = 0.26667.
    t = _walk([(0, 0), (1, 0), (1, 1)], [3.0, 2.5, 2.2])
    m = t.result()
    assert not m.success and m.spl == 0.0
    assert m.soft_spl == pytest.approx(0.8 / 3.0)
    assert m.as_dict()["difficulty"] == "medium"


def test_soft_spl_clips_at_zero_and_long_paths() -> None:
    assert soft_spl(final_distance=4.0, start_distance=3.0, path_length=1.0) == 0.0  # ended farther away
    # Halfway (d_T = 1.5 of 3) after a 6 m walk: 0.5 * 3 / 6 = 0.25.
    assert soft_spl(1.5, 3.0, 6.0) == pytest.approx(0.25)
    assert spl(True, 2.0, 8.0) == pytest.approx(0.25)
    assert spl(False, 2.0, 2.0) == 0.0
    assert spl(True, 0.0, 0.0) == 1.0


def test_mean_ci95_student_t() -> None:
    # [1, 0, 1, 1]: mean 0.75, sample std 0.5, t_{0.975, 3} = 3.182446 -> half-width 3.182446 * 0.5 / 2.
    s = mean_ci95([1, 0, 1, 1])
    assert s["mean"] == pytest.approx(0.75)
    assert s["std"] == pytest.approx(0.5)
    assert s["ci95"] == pytest.approx(3.182446305 * 0.5 / 2.0, rel=1e-6)
    assert s["low"] == pytest.approx(0.75 - s["ci95"]) and s["n"] == 4
    one = mean_ci95([0.3])
    assert one["mean"] == pytest.approx(0.3) and math.isnan(one["ci95"])
    assert mean_ci95([])["n"] == 0


def _record(eid: str, success: bool, spl_value: float, band: str) -> EpisodeMetrics:
    return EpisodeMetrics(eid, "procgen/80000", success, spl_value, spl_value, 0.1, 3.0, 3.0, 0, 12, band)


def test_aggregate_and_by_band() -> None:
    records = [_record("0", True, 0.8, "easy"), _record("1", False, 0.0, "hard"), _record("2", True, 0.6, "easy")]
    summary = aggregate(records)
    assert summary["success"]["mean"] == pytest.approx(2 / 3)
    assert summary["spl"]["mean"] == pytest.approx((0.8 + 0.0 + 0.6) / 3)
    assert summary["steps"]["n"] == 3
    # Rows read back from JSON aggregate the same way.
    assert aggregate([r.as_dict() for r in records])["spl"]["mean"] == pytest.approx(summary["spl"]["mean"])
    by_band = aggregate_by(records)
    assert set(by_band) == {"easy", "hard"}
    assert by_band["easy"]["spl"]["mean"] == pytest.approx(0.7)
    assert by_band["hard"]["success"]["mean"] == 0.0
    line = format_summary(summary)
    assert line.startswith("success 0.667 ±") and "(n=3)" in line
