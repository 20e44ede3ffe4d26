"""Why the topological agent fails: per-step goal sightings and an exclusive failure breakdown (issue 29, item 1).

The breakdown decides what to fix next - the STOP decision, last-mile goal matching, or exploration -
so it is reported by `autonav eval` for this agent kind. It has two parts:

* :class:`GoalSightings` - logged during an episode by the evaluation policy, one :meth:`GoalSightings.observe`
  per pose: the geodesic distance to the goal (the simulator's own), whether the goal *position* is in the
  camera's view (inside the horizontal FOV, within :data:`VIEW_RANGE` metres and with a free line of sight
  in the occupancy grid, the simulator's exact geometry) and, where the agent has one, the goal-view
  similarity the agent itself computes (F_Loc of the view and goal embeddings, TM-Eq. 1's probability, and
  the goal-reached head's probability). At the episode's end :meth:`GoalSightings.columns` becomes extra
  columns of the episode's record.
* :func:`classify_failure` / :func:`failure_breakdown` - pure functions over records (plain dicts), so a
  results.json can be re-analysed and the rules are tested without a simulator.

Categories of a failed episode (exclusive; every failure is exactly one). With STOP in the action space an
ImageNav episode ends either with STOP or at the step cap, and the agent either did or did not *see* the
goal (geodesic distance under the success radius at some step, or the goal position in view):

=========================== ============================================================================
``saw_goal_stopped_far``     saw the goal, then called STOP at least the success radius away from it
                             (VGM supplement Fig. 2b: "not close enough" and false stops after a sighting)
``saw_goal_never_stopped``   saw the goal, hit the step cap without STOP: the STOP decision never fired
                             or the agent walked away (last-mile failure)
``never_saw_stopped_far``    never saw the goal and called STOP somewhere else ("false stop")
``never_saw_never_stopped``  never saw the goal and hit the step cap: exploration failed ("time over")
=========================== ============================================================================

Collisions are not a category (a colliding agent still ends in one of the four); the breakdown reports,
per category, the share of episodes with a collision and their mean count ("stuck on obstacles").
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from autonav.sim.agent import Action, AgentState
from autonav.sim.geodesic import _segment_free
from autonav.sim.occupancy import OccupancyGrid

VIEW_RANGE = 3.0
"""Metres: a goal position farther than this counts as not seen, even in the FOV with a free line of sight
(at 64x64 pixels a spot beyond a few metres covers a handful of pixels; 3 m is three success radii)."""

CATEGORIES: tuple[str, ...] = ("saw_goal_stopped_far", "saw_goal_never_stopped", "never_saw_stopped_far",
                               "never_saw_never_stopped")
"""The exclusive failure categories, in report order (module docstring)."""

SIGHTING_COLUMNS: tuple[str, ...] = ("stopped", "goal_near", "goal_in_view", "saw_goal", "min_goal_distance",
                                     "steps_in_view", "first_seen_step")
"""Record columns every logged episode gets (``goal_similarity_max`` / ``goal_head_max`` only where the agent
computes them)."""


def goal_in_view(grid: OccupancyGrid, pose: AgentState, goal_xy: tuple[float, float], hfov_deg: float,
                 max_range: float = VIEW_RANGE) -> bool:
    """Whether the goal position is in the camera's view from ``pose``: within ``max_range`` metres, inside
    the horizontal FOV (``hfov_deg`` >= 360: a panorama, any bearing) and with every half-cell sample of the
    straight segment free in ``grid`` (as the geodesic solver's line-of-sight test)."""
    dx, dy = float(goal_xy[0]) - float(pose.x), float(goal_xy[1]) - float(pose.y)
    dist = math.hypot(dx, dy)
    if dist > max_range:
        return False
    if dist > 1e-9 and hfov_deg < 360.0:
        bearing = math.atan2(dy, dx) - float(pose.yaw)
        bearing = math.atan2(math.sin(bearing), math.cos(bearing))  # wrap to (-pi, pi]
        if abs(bearing) > math.radians(hfov_deg) / 2.0:
            return False
    return _segment_free(grid, (float(pose.x), float(pose.y)), (float(goal_xy[0]), float(goal_xy[1])))


@dataclass
class GoalSightings:
    """What one episode showed of its goal, accumulated pose by pose (module docstring).

    Args:
        success_distance: the task's success radius; "near" is a geodesic distance below it.
        hfov_deg: the camera's horizontal FOV (360 for panoramas).
        max_range: :data:`VIEW_RANGE` unless told.
    """

    success_distance: float
    hfov_deg: float
    max_range: float = VIEW_RANGE
    poses: int = 0
    min_goal_distance: float = math.inf
    steps_in_view: int = 0
    first_seen_step: int = -1
    similarity_max: float | None = None
    head_max: float | None = None

    def observe(self, grid: OccupancyGrid, geodesic: float, pose: AgentState, goal_xy: tuple[float, float],
                step: int, similarity: float | None = None, head: float | None = None) -> None:
        """Log one pose: its geodesic distance to the goal, the view test and the agent's own goal scores."""
        self.poses += 1
        if math.isfinite(geodesic):
            self.min_goal_distance = min(self.min_goal_distance, float(geodesic))
        in_view = goal_in_view(grid, pose, goal_xy, self.hfov_deg, self.max_range)
        self.steps_in_view += int(in_view)
        if self.first_seen_step < 0 and (in_view or geodesic < self.success_distance):
            self.first_seen_step = int(step)
        if similarity is not None:
            self.similarity_max = max(float(similarity), self.similarity_max if self.similarity_max is not None
                                      else -math.inf)
        if head is not None:
            self.head_max = max(float(head), self.head_max if self.head_max is not None else -math.inf)

    def columns(self, stopped: bool) -> dict[str, float]:
        """The episode's extra record columns (``stopped``: its last action was STOP)."""
        near = self.min_goal_distance < self.success_distance
        out = {"stopped": float(stopped), "goal_near": float(near), "goal_in_view": float(self.steps_in_view > 0),
               "saw_goal": float(near or self.steps_in_view > 0),
               "min_goal_distance": self.min_goal_distance if math.isfinite(self.min_goal_distance) else -1.0,
               "steps_in_view": float(self.steps_in_view), "first_seen_step": float(self.first_seen_step)}
        if self.similarity_max is not None:
            out["goal_similarity_max"] = self.similarity_max
        if self.head_max is not None:
            out["goal_head_max"] = self.head_max
        return out


def observe_state(sightings: GoalSightings, state: Any, similarity: float | None = None,
                  head: float | None = None) -> None:
    """:meth:`GoalSightings.observe` for an :class:`autonav.evaluation.EvalState` (its live simulator and pose)."""
    goal = tuple(state.episode.goal_xy)
    pose = state.agent
    geodesic = float(state.sim.geodesic_distance((float(pose.x), float(pose.y)), goal))
    sightings.observe(state.sim.grid, geodesic, pose, goal, state.step, similarity, head)


def stopped_at_end(state: Any) -> bool:
    """Whether the episode's last action was STOP (else it ended at the step cap)."""
    return state.prev_action is not None and int(state.prev_action) == int(Action.STOP)


class WithSightings:
    """Any ``policy(obs, state)`` with the goal sightings logged: the breakdown for scripted policies and
    baselines. The running :class:`GoalSightings` sits in ``state.memory["sightings"]`` (the wrapped policy
    may read it) and becomes the episode's extra columns."""

    def __init__(self, policy: Any, success_distance: float, hfov_deg: float, max_range: float = VIEW_RANGE) -> None:
        self.policy, self.success_distance, self.hfov_deg, self.max_range = policy, success_distance, hfov_deg, max_range

    def __call__(self, obs: dict[str, Any], state: Any) -> int:
        if "sightings" not in state.memory:
            state.memory["sightings"] = GoalSightings(self.success_distance, self.hfov_deg, self.max_range)
        observe_state(state.memory["sightings"], state)
        return int(self.policy(obs, state))

    def episode_extras(self, state: Any) -> dict[str, float]:
        sightings: GoalSightings = state.memory["sightings"]
        stopped = stopped_at_end(state)
        if not stopped:
            observe_state(sightings, state)
        inner = getattr(self.policy, "episode_extras", None)
        return {**(inner(state) if callable(inner) else {}), **sightings.columns(stopped)}


def _row(record: Any) -> dict[str, Any]:
    return record.as_dict() if hasattr(record, "as_dict") else dict(record)


def classify_failure(row: Mapping[str, Any]) -> str | None:
    """The failure category of one record (None: a success, or a record without the sighting columns)."""
    if bool(row.get("success")) or "saw_goal" not in row or "stopped" not in row:
        return None
    saw, stopped = bool(row["saw_goal"]), bool(row["stopped"])
    if saw:
        return "saw_goal_stopped_far" if stopped else "saw_goal_never_stopped"
    return "never_saw_stopped_far" if stopped else "never_saw_never_stopped"


def failure_breakdown(records: Iterable[Any]) -> dict[str, Any]:
    """The failure breakdown of records carrying :data:`SIGHTING_COLUMNS` (empty dict if none does).

    ``failed``/``episodes`` count; ``categories[c]`` holds ``count``, ``share`` (of the failures), ``collided``
    (share with at least one collision), ``mean_collisions``, ``mean_final_distance`` and
    ``mean_min_distance``; ``saw_goal``, ``stopped``, ``collided`` are shares of the failures; ``recognised``
    is, where the agent has a goal similarity, the share of failures that saw the goal whose best similarity
    exceeded ``0.5`` (the agent knew it was there), and ``successes_saw_goal`` a sanity check (1.0).
    """
    rows = [_row(r) for r in records]
    rows = [r for r in rows if "saw_goal" in r and "stopped" in r]
    if not rows:
        return {}
    failed = [r for r in rows if not bool(r.get("success"))]
    out: dict[str, Any] = {"episodes": len(rows), "failed": len(failed), "categories": {}}
    for name in CATEGORIES:
        group = [r for r in failed if classify_failure(r) == name]
        collisions = np.array([float(r.get("collisions", 0)) for r in group])
        out["categories"][name] = {
            "count": len(group), "share": len(group) / len(failed) if failed else 0.0,
            "collided": float(np.mean(collisions > 0)) if group else 0.0,
            "mean_collisions": float(np.mean(collisions)) if group else 0.0,
            "mean_final_distance": float(np.mean([float(r["distance_to_goal"]) for r in group])) if group else 0.0,
            "mean_min_distance": float(np.mean([float(r["min_goal_distance"]) for r in group])) if group else 0.0,
        }
    if failed:
        out["saw_goal"] = float(np.mean([bool(r["saw_goal"]) for r in failed]))
        out["stopped"] = float(np.mean([bool(r["stopped"]) for r in failed]))
        out["collided"] = float(np.mean([float(r.get("collisions", 0)) > 0 for r in failed]))
        saw = [r for r in failed if bool(r["saw_goal"]) and "goal_similarity_max" in r]
        if saw:
            out["recognised"] = float(np.mean([float(r["goal_similarity_max"]) > 0.5 for r in saw]))
    wins = [r for r in rows if bool(r.get("success"))]
    if wins:
        out["successes_saw_goal"] = float(np.mean([bool(r["saw_goal"]) for r in wins]))
    return out


def breakdown_lines(breakdown: Mapping[str, Any]) -> list[str]:
    """Console lines of :func:`failure_breakdown` (none when it is empty or nothing failed)."""
    if not breakdown or not breakdown.get("failed"):
        return []
    lines = [f"failures: {breakdown['failed']} of {breakdown['episodes']} episodes; saw the goal "
             f"{breakdown['saw_goal']:.0%}, called STOP {breakdown['stopped']:.0%}, collided {breakdown['collided']:.0%}"
             + (f", recognised it (similarity > 0.5) in {breakdown['recognised']:.0%} of those that saw it"
                if "recognised" in breakdown else "")]
    for name in CATEGORIES:
        c = breakdown["categories"][name]
        if c["count"]:
            lines.append(f"  {name}: {c['count']} ({c['share']:.0%}), final distance {c['mean_final_distance']:.2f} m, "
                         f"closest {c['mean_min_distance']:.2f} m, collided {c['collided']:.0%}")
    return lines


def failure_columns(records: Sequence[Any]) -> list[str | None]:
    """Each record's category (None for successes), in record order: the per-episode column of results.json."""
    return [classify_failure(_row(r)) for r in records]


__all__ = ["CATEGORIES", "GoalSightings", "SIGHTING_COLUMNS", "VIEW_RANGE", "WithSightings", "breakdown_lines", "classify_failure",
           "failure_breakdown", "failure_columns", "goal_in_view", "observe_state", "stopped_at_end"]
