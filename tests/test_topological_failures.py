"""The failure breakdown of the topological agent (issue 29, item 1): sightings on a real scene, scripted
episodes of every kind, the pure classification, and its place in `autonav eval`'s output."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from autonav.envs.config import ImageNavConfig
from autonav.episodes import Episode, generate_episodes
from autonav.evaluation import evaluate
from autonav.sim.agent import Action, AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.simulator import SimConfig, Simulator
from autonav.topological.failures import (
    CATEGORIES,
    WithSightings,
    breakdown_lines,
    classify_failure,
    failure_breakdown,
    goal_in_view,
)

SIM = SimConfig(width=32, height=32)
RADIUS = 1.0


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 6, seed=3, bands=["medium"], episodes_per_scene=6, sim_config=SIM)


def _unseen_from_start(episodes: list[Episode]) -> Episode:
    """An episode whose goal no heading of the start pose sees (so turning in place never sees it)."""
    for ep in episodes:
        sim = Simulator(_scene(ep), SIM)
        if not goal_in_view(sim.grid, AgentState(*ep.start_xy, ep.start_yaw), ep.goal_xy, 360.0):
            return ep
    pytest.skip("every episode's goal is visible from its start")


def _scene(ep: Episode) -> int:
    from autonav.sim.splits import parse_scene_id

    return parse_scene_id(ep.scene_id)


def _run(policy, episode: Episode, max_steps: int) -> dict:
    config = ImageNavConfig(sim=SIM, max_steps=max_steps, success_distance=RADIUS)
    result = evaluate(WithSightings(policy, RADIUS, SIM.hfov), [episode], "imagenav", config, split="val")
    return result.records[0].as_dict()


def turn_left(obs, state) -> int:
    return int(Action.TURN_LEFT)


def stop_now(obs, state) -> int:
    return int(Action.STOP)


def _expert(state) -> ShortestPathExpert:
    if "expert" not in state.memory:
        state.memory["expert"] = ShortestPathExpert(state.sim, state.episode.goal_xy, 0.3, with_stop=False)
    return state.memory["expert"]


def stop_when_seen(obs, state) -> int:
    """Walk the shortest path; STOP as soon as the goal is in view while still >= 1.2 m away."""
    d = state.sim.geodesic_distance((state.agent.x, state.agent.y), state.episode.goal_xy)
    if state.memory["sightings"].steps_in_view > 0 and d >= 1.2:
        return int(Action.STOP)
    return int(_expert(state).action(state.agent))


def reach_but_never_stop(obs, state) -> int:
    d = state.sim.geodesic_distance((state.agent.x, state.agent.y), state.episode.goal_xy)
    return int(Action.TURN_LEFT) if d < 0.5 else int(_expert(state).action(state.agent))


def reach_and_stop(obs, state) -> int:
    d = state.sim.geodesic_distance((state.agent.x, state.agent.y), state.episode.goal_xy)
    return int(Action.STOP) if d < 0.5 else int(_expert(state).action(state.agent))


def test_goal_in_view_uses_fov_range_and_line_of_sight(episodes: list[Episode]) -> None:
    ep = episodes[0]
    sim = Simulator(_scene(ep), SIM)
    gx, gy = ep.goal_xy
    facing = [(gx - 1.0 * math.cos(a), gy - 1.0 * math.sin(a), a) for a in (0.0, math.pi / 2, math.pi, -math.pi / 2)]
    free = [(x, y, a) for x, y, a in facing if sim.grid.is_free((x, y))
            and goal_in_view(sim.grid, AgentState(x, y, a), ep.goal_xy, 360.0)]
    assert free, "no free pose 1 m from the goal with a line of sight"
    x, y, a = free[0]
    assert goal_in_view(sim.grid, AgentState(x, y, a), ep.goal_xy, 90.0)  # facing it
    assert not goal_in_view(sim.grid, AgentState(x, y, a + math.pi), ep.goal_xy, 90.0)  # back turned
    assert not goal_in_view(sim.grid, AgentState(x, y, a), ep.goal_xy, 90.0, max_range=0.5)  # beyond range


def test_scripted_episodes_of_each_kind(episodes: list[Episode]) -> None:
    unseen = _unseen_from_start(episodes)
    never = _run(turn_left, unseen, 40)  # a full turn in place
    assert never["saw_goal"] == 0 and never["stopped"] == 0 and never["steps"] == 40
    assert never["min_goal_distance"] > RADIUS and never["first_seen_step"] == -1
    assert classify_failure(never) == "never_saw_never_stopped"

    false_stop = _run(stop_now, unseen, 40)
    assert false_stop["stopped"] == 1 and false_stop["steps"] == 1 and not false_stop["success"]
    assert classify_failure(false_stop) == "never_saw_stopped_far"

    # The goal position comes into view 1-2.5 m away on these cluttered scenes: take the first episode
    # whose goal is seen while still >= 1.2 m away.
    far = next((r for r in (_run(stop_when_seen, ep, 120) for ep in episodes) if r["stopped"]), None)
    assert far is not None, "no episode shows its goal from >= 1.2 m"
    assert far["goal_in_view"] == 1 and far["stopped"] == 1 and far["distance_to_goal"] >= RADIUS
    assert classify_failure(far) == "saw_goal_stopped_far"

    overlooked = _run(reach_but_never_stop, unseen, 120)
    assert overlooked["goal_near"] == 1 and overlooked["stopped"] == 0 and overlooked["steps"] == 120
    assert overlooked["min_goal_distance"] < 0.5
    assert classify_failure(overlooked) == "saw_goal_never_stopped"

    success = _run(reach_and_stop, unseen, 120)
    assert success["success"] and success["saw_goal"] == 1 and classify_failure(success) is None

    report = failure_breakdown([never, false_stop, far, overlooked, success])
    assert report["episodes"] == 5 and report["failed"] == 4 and report["successes_saw_goal"] == 1.0
    assert all(report["categories"][c]["count"] == 1 for c in CATEGORIES)
    assert report["saw_goal"] == 0.5 and report["stopped"] == 0.5
    lines = breakdown_lines(report)
    assert lines[0].startswith("failures: 4 of 5 episodes") and len(lines) == 5


def test_breakdown_is_a_pure_function_of_the_rows() -> None:
    def row(success: bool, saw: bool, stopped: bool, collisions: int = 0, sim: float | None = None) -> dict:
        r = {"episode_id": "e", "success": success, "saw_goal": float(saw), "stopped": float(stopped),
             "collisions": collisions, "distance_to_goal": 2.0, "min_goal_distance": 0.5 if saw else 3.0}
        if sim is not None:
            r["goal_similarity_max"] = sim
        return r

    rows = [row(True, True, True), row(False, True, True, 2, 0.9), row(False, True, False, 0, 0.1),
            row(False, False, False, 3), row(False, False, False)]
    report = failure_breakdown(rows)
    cats = report["categories"]
    assert report["failed"] == 4
    assert cats["saw_goal_stopped_far"]["count"] == 1 and cats["saw_goal_stopped_far"]["collided"] == 1.0
    assert cats["never_saw_never_stopped"]["count"] == 2 and cats["never_saw_never_stopped"]["mean_collisions"] == 1.5
    assert cats["never_saw_stopped_far"]["count"] == 0 and cats["never_saw_never_stopped"]["share"] == 0.5
    assert report["recognised"] == 0.5  # one of the two that saw it had similarity above 0.5
    assert failure_breakdown([{"success": False}]) == {}  # records without sighting columns
    assert classify_failure({"success": False}) is None


def test_eval_reports_the_breakdown(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """`autonav eval` of a (fresh) topological agent: results.json's ``failures`` and the console lines."""
    from autonav.agents import topological as kind
    from autonav.cli import main as autonav_main
    from tests.test_topological_goal_head import tiny_config, tiny_arch

    config = tiny_config()
    ckpt = kind.build(tiny_arch(), config)
    path = tmp_path / "agent.pt"
    kind.save(path, ckpt)
    out = tmp_path / "results.json"
    code = autonav_main(["eval", "--checkpoint", str(path), "--episodes", "2", "--workers", "0", "--maps", "0",
                         "--bands", "easy", "--out", str(out), "--no-progress"])
    assert code == 0
    doc = json.loads(out.read_text())
    rows = doc["episodes"] if "episodes" in doc else doc["per_episode"]
    assert all("saw_goal" in r and "stopped" in r and "goal_similarity_max" in r for r in rows)
    failures = doc["failures"]
    assert failures["episodes"] == 2 and set(failures["categories"]) == set(CATEGORIES)
    assert len(failures["by_episode"]) == failures["failed"]
    if failures["failed"]:
        assert "failures:" in capsys.readouterr().out
