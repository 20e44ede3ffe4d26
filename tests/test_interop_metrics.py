"""Metric edge cases against habitat-lab's definitions (issue 28, item 4; item 5.14's bounded interval).

habitat-lab 0.3.x's ``Success``, ``SPL`` and ``SoftSPL`` (``habitat/tasks/nav/nav.py``) are re-stated in
:class:`HabitatMeasures` with their own update rule, and replayed on our environments' trajectories:
with STOP ours is Habitat's; without STOP ours is Habitat's with an oracle calling STOP on the first step
inside the radius; at d_0 = 0 Habitat raises and ours is the episode's success (autonav/metrics.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from autonav.envs import PointNavConfig, PointNavEnv
from autonav.episodes import Episode, generate_episodes, yaw_to_quaternion
from autonav.metrics import MetricTracker, aggregate, aggregate_by, mean_ci95, proportion_ci95, soft_spl, spl
from autonav.sim.agent import Action
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import parse_scene_id

SMALL = SimConfig(width=32, height=32)


class HabitatMeasures:
    """habitat-lab 0.3.x's Success / SPL / SoftSPL, updated at reset and after every action as Habitat does."""

    def __init__(self, start_xy: tuple[float, float], start_distance: float, success_distance: float) -> None:
        self.radius = success_distance
        self.d0 = start_distance
        self.previous = np.asarray(start_xy, dtype=float)
        self.walked = 0.0
        self.update(start_xy, start_distance, stop_called=False)  # reset_metric calls update_metric

    def update(self, xy: tuple[float, float], distance: float, stop_called: bool) -> None:
        position = np.asarray(xy, dtype=float)
        self.walked += float(np.linalg.norm(position - self.previous, ord=2))
        self.previous = position
        self.success = 1.0 if stop_called and distance < self.radius else 0.0
        self.spl = self.success * (self.d0 / max(self.d0, self.walked))
        soft_success = max(0, (1 - distance / self.d0))  # ZeroDivisionError at d_0 = 0, as in Habitat
        self.soft_spl = soft_success * (self.d0 / max(self.d0, self.walked))


@pytest.fixture(scope="module")
def episode() -> Episode:
    return generate_episodes("val", 1, seed=5, bands="easy")[0]


def replay(env: PointNavEnv, actions: Any, oracle_stop: bool = False) -> tuple[dict[str, Any], HabitatMeasures]:
    """Run ``actions(env)`` to the end of an episode; Habitat's measures follow the same poses and distances."""
    _, info = env.reset()
    habitat = HabitatMeasures(env.current_episode.start_xy, info["distance_to_goal"], env.config.success_distance)
    done = False
    while not done:
        action = actions(env)
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        stop = (env.config.use_stop and action == Action.STOP) or (oracle_stop and terminated)
        habitat.update(env.trajectory[-1][:2], info["distance_to_goal"], stop_called=stop)
    return info, habitat


def expert_actions(with_stop: bool):  # noqa: ANN201 - a policy callable
    def act(env: PointNavEnv) -> int:
        expert = ShortestPathExpert(env.sim, env.current_episode.goal_xy, env.config.success_distance, with_stop=with_stop)
        return expert.action(env.sim.state)
    return act


def assert_same(info: dict[str, Any], habitat: HabitatMeasures) -> None:
    assert float(info["success"]) == habitat.success
    assert info["spl"] == pytest.approx(habitat.spl, abs=1e-12)
    assert info["soft_spl"] == pytest.approx(habitat.soft_spl, abs=1e-12)


def test_success_with_stop_is_habitats(episode: Episode) -> None:
    env = PointNavEnv(PointNavConfig(sim=SMALL, use_stop=True, max_steps=200), "val", [episode])
    info, habitat = replay(env, expert_actions(with_stop=True))
    assert info["success"] and habitat.success == 1.0
    assert_same(info, habitat)
    info, habitat = replay(env, lambda env: int(Action.STOP))  # STOP at the start, 1.5 m or more away
    assert not info["success"] and info["soft_spl"] == 0.0
    assert_same(info, habitat)
    env.close()


def near_goal(base: Episode, offset: float = 0.3) -> Episode:
    """A start ``offset`` m from the goal, facing it over free floor: one forward step enters the 0.2 m radius."""
    sim = Simulator(parse_scene_id(base.scene_id), SMALL)
    gx, gy = base.goal_xy
    for k in range(36):
        yaw = 2 * math.pi * k / 36
        sx, sy = gx - offset * math.cos(yaw), gy - offset * math.sin(yaw)
        if sim.grid.are_free(np.linspace((sx, sy), (gx, gy), 20)).all() and sim.geodesic_distance((sx, sy), (gx, gy)) < offset + 0.02:
            sim.close()
            return Episode("near", base.scene_id, [sx, sy, 0.0], yaw_to_quaternion(yaw), base.goals, {"difficulty": "easy"})
    raise AssertionError("no free approach to the goal")


def test_reaching_the_goal_without_calling_stop_fails_as_in_habitat(episode: Episode) -> None:
    env = PointNavEnv(PointNavConfig(sim=SMALL, use_stop=True, max_steps=3), "val", [near_goal(episode)])
    actions = iter([Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_LEFT])
    info, habitat = replay(env, lambda env: int(next(actions)))
    assert info["distance_to_goal"] < 0.2 and not info["success"] and info["spl"] == 0.0
    assert_same(info, habitat)
    env.close()


def test_success_without_stop_is_habitats_with_an_oracle_stop(episode: Episode) -> None:
    env = PointNavEnv(PointNavConfig(sim=SMALL, use_stop=False, max_steps=200), "val", [episode])
    info, oracle = replay(env, expert_actions(with_stop=False), oracle_stop=True)
    assert info["success"] and info["distance_to_goal"] < 0.2
    assert_same(info, oracle)  # the episode ends on the first step inside the radius: an oracle's STOP
    _, no_stop = replay(env, expert_actions(with_stop=False))
    assert no_stop.success == 0.0  # Habitat has no success without STOP: the two must not be compared
    env.close()


def test_start_on_the_goal() -> None:
    with pytest.raises(ZeroDivisionError):
        HabitatMeasures((0.0, 0.0), 0.0, 0.2)  # habitat-lab's SoftSPL divides by d_0
    for success in (True, False):
        tracker = MetricTracker()
        tracker.reset("0", "procgen/80000", (0.0, 0.0), 0.0)
        tracker.step((0.25, 0.0), 0.25, collided=False)
        tracker.mark_success(success)
        m = tracker.result()
        assert m.spl == m.soft_spl == float(success)  # nothing to walk: success is all there is to score
    assert soft_spl(0.5, 0.0, 1.0) == 0.0 and soft_spl(0.0, 0.0, 0.0, success=True) == 1.0
    assert spl(True, 0.0, 3.0) == 1.0 and spl(False, 0.0, 0.0) == 0.0


def test_success_interval_stays_inside_zero_one() -> None:
    lopsided = [1.0, 0.0, 0.0]
    assert mean_ci95(lopsided)["low"] < 0  # the t interval the summary used to give a proportion
    s = proportion_ci95(lopsided)
    # Wilson, z = 1.96, 1 of 3: centre (1/3 + z^2/6) / (1 + z^2/3), half-width z sqrt(2/27 + z^2/36) / (1 + z^2/3).
    assert s["low"] == pytest.approx(0.0615, abs=1e-4) and s["high"] == pytest.approx(0.7923, abs=1e-4)
    assert s["mean"] == pytest.approx(1 / 3) and s["ci95"] == pytest.approx((s["high"] - s["low"]) / 2)
    for values in ([1.0], [0.0], [1.0] * 5, [0.0] * 40, [1.0, 0.0] * 7):
        s = proportion_ci95(values)
        assert 0.0 <= s["low"] <= s["mean"] <= s["high"] <= 1.0 and s["high"] > s["low"]
    assert proportion_ci95([1.0] * 5)["high"] == 1.0 and proportion_ci95([1.0] * 5)["low"] == pytest.approx(0.5655, abs=1e-4)
    assert proportion_ci95([])["n"] == 0
    with pytest.raises(ValueError, match="0 or 1"):
        proportion_ci95([0.5])

    rows = [{"success": s, "spl": 0.5 * s, "difficulty": "hard"} for s in (True, False, False)]
    assert aggregate(rows)["success"]["low"] >= 0.0 and aggregate_by(rows)["hard"]["success"]["low"] >= 0.0
    assert aggregate(rows)["spl"] == mean_ci95([0.5, 0.0, 0.0])  # the other metrics keep their t interval
