"""Kinematic disc agent: discrete actions, collision against the inflated occupancy grid, wall sliding.

There is no physics: the agent is a point on the grid whose obstacles are already grown by its radius.
A forward step is checked in sub-steps of half a grid cell, so it never tunnels through a thin wall. A
blocked step slides: among the straight move cut short at first contact and the move's two axis-aligned
components (each also cut short), the one with the most progress along the intended direction is taken, so
walking into a wall at an angle moves the agent along it instead of freezing it. Such a step reports
``collided=True`` (Habitat semantics: any contact counts, even if the agent still moved).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from autonav.sim.occupancy import OccupancyGrid


class Action(IntEnum):
    """Discrete actions; tasks without STOP use the first three (``Discrete(3)``)."""

    MOVE_FORWARD = 0
    TURN_LEFT = 1
    TURN_RIGHT = 2
    STOP = 3


NUM_ACTIONS: int = len(Action)
"""Every action, STOP included: the action space of tasks with STOP (the topological agent's ImageNav)."""
NUM_MOTION_ACTIONS: int = int(Action.STOP)
"""The motion actions before STOP: the ``Discrete(3)`` prefix of tasks without it (PointNav, the seed's setting),
and what random walks and expert labels without STOP draw from."""


@dataclass(frozen=True)
class AgentState:
    """2-D pose: position in metres (world frame, z up) and yaw in radians (0 along +x, CCW positive)."""

    x: float
    y: float
    yaw: float

    @property
    def position(self) -> tuple[float, float]:
        return (self.x, self.y)

    @property
    def heading(self) -> tuple[float, float]:
        """Unit vector the agent faces."""
        return (math.cos(self.yaw), math.sin(self.yaw))


@dataclass(frozen=True)
class StepResult:
    """Outcome of one action: the new state and whether the agent touched an obstacle."""

    state: AgentState
    collided: bool


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def step_agent(
    state: AgentState,
    action: int,
    grid: OccupancyGrid,
    forward_step: float = 0.25,
    turn_radians: float = math.radians(10.0),
) -> StepResult:
    """Apply ``action`` to ``state``; STOP and turns never collide. O(1) in the grid size."""
    if action == Action.TURN_LEFT:
        return StepResult(AgentState(state.x, state.y, wrap_angle(state.yaw + turn_radians)), False)
    if action == Action.TURN_RIGHT:
        return StepResult(AgentState(state.x, state.y, wrap_angle(state.yaw - turn_radians)), False)
    if action == Action.STOP:
        return StepResult(state, False)
    if action != Action.MOVE_FORWARD:
        raise ValueError(f"action {action!r}: expected one of {[int(a) for a in Action]}")
    dx, dy = forward_step * math.cos(state.yaw), forward_step * math.sin(state.yaw)
    x, y, collided = move_with_sliding(grid, state.x, state.y, dx, dy)
    return StepResult(AgentState(x, y, state.yaw), collided)


def move_with_sliding(grid: OccupancyGrid, x: float, y: float, dx: float, dy: float) -> tuple[float, float, bool]:
    """Move the point (x, y) by (dx, dy) without entering blocked cells; returns (x', y', collided)."""
    frac = _free_fraction(grid, x, y, dx, dy)
    if frac >= 1.0:
        return x + dx, y + dy, False
    norm2 = dx * dx + dy * dy
    best = (frac * dx, frac * dy)
    best_progress = frac * norm2
    for cx, cy in ((dx, 0.0), (0.0, dy)):
        if cx == 0.0 and cy == 0.0:
            continue
        f = _free_fraction(grid, x, y, cx, cy)
        progress = f * (cx * dx + cy * dy)
        if progress > best_progress + 1e-12:
            best, best_progress = (f * cx, f * cy), progress
    return x + best[0], y + best[1], True


def _free_fraction(grid: OccupancyGrid, x: float, y: float, dx: float, dy: float) -> float:
    """Largest fraction t in [0, 1] (on the sub-step lattice) such that the path up to t stays free."""
    length = math.hypot(dx, dy)
    n = max(1, int(math.ceil(length / (0.5 * grid.resolution))))
    t = np.arange(1, n + 1) / n
    pts = np.empty((n, 2))
    pts[:, 0] = x + t * dx
    pts[:, 1] = y + t * dy
    ok = grid.are_free(pts)
    if ok.all():
        return 1.0
    first_blocked = int(np.argmin(ok))
    return float(t[first_blocked - 1]) if first_blocked > 0 else 0.0
