"""Shortest-path expert: the optimal next action (and soft labels) from any free pose.

Cost-to-go of a pose, in actions::

    C(p, yaw) = D(p) / forward_step + turns(yaw, heading to the look-ahead waypoint of p)

where ``D`` is the geodesic distance (bilinear in the goal's field) and ``turns`` is the number of
turn actions needed to bring the heading within half a turn of the direction towards the waypoint. The
waypoint is the farthest point, up to ``lookahead`` tree steps down the goal's shortest-path tree, that is
in straight line of sight on the inflated grid. Steering at it rather than along the local gradient cuts
corners the way the true shortest path does and does not hug inflated obstacle corners, which is what
makes a gradient follower oscillate or get stuck.

Each action is scored by ``Q(a) = 1 + C(outcome of a)`` (made consistent across a corner, see
:meth:`ShortestPathExpert.q_values`), the outcome computed with the real kinematics
(including wall sliding), so the expert works from any state: it never relies on a stored plan or on
states it visited itself (DAgger relabelling). A forward move that does not move at all scores ``inf``,
so the expert cannot stall against an obstacle. STOP is chosen (when enabled) as soon as the geodesic
distance is below ``goal_radius``.
"""

from __future__ import annotations

import math

import numpy as np

from autonav.sim.agent import Action, AgentState, wrap_angle
from autonav.sim.geodesic import GoalField, goal_distance
from autonav.sim.simulator import Simulator

_MOTIONS = (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)


class ShortestPathExpert:
    """Greedy one-step look-ahead on the cost-to-go above; optimal up to the grid's 1.3 % geodesic error."""

    def __init__(
        self,
        sim: Simulator,
        goal_xy: tuple[float, float],
        goal_radius: float = 0.2,
        with_stop: bool = True,
        lookahead: int = 24,
        tolerance: float = 0.1,
    ) -> None:
        self.sim = sim
        self.goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
        self.goal_radius = float(goal_radius)
        self.with_stop = with_stop
        self.lookahead = int(lookahead)
        self.tolerance = float(tolerance)
        """Actions whose Q is within this many actions of the best share the soft label."""
        self._goal: GoalField = sim.geodesic.get(self.goal_xy)
        self._step = sim.config.forward_step
        self._turn = math.radians(sim.config.turn_degrees)

    @property
    def num_actions(self) -> int:
        return 4 if self.with_stop else 3

    def distance(self, xy: tuple[float, float]) -> float:
        """Geodesic distance from ``xy`` to the goal in metres."""
        return goal_distance(self._goal, self.sim.grid, xy)

    def q_values(self, state: AgentState) -> np.ndarray:
        """Cost-to-go (in actions) after taking each action: 3 motion actions, plus STOP when enabled.

        All three share the turns the path itself will need later, which cancel; what differs is the
        turning between here and the forward outcome p': forward pays it as the heading error at p',
        a turn pays it as the change of the path direction from p to p'. Without that term a turn would
        look cheaper than a forward step just before every corner (the corner's turn hidden behind it).
        """
        q = np.full(self.num_actions, np.inf)
        d = self.distance(state.position)
        if not math.isfinite(d):
            return q
        if self.with_stop:
            q[Action.STOP] = 0.0 if d < self.goal_radius else np.inf
        heading = self.waypoint_heading(state.position)
        fwd, _ = self.sim.peek(state, Action.MOVE_FORWARD)
        path_turns = 0.0
        if math.hypot(fwd.x - state.x, fwd.y - state.y) >= 1e-3:
            d_fwd = self.distance(fwd.position)
            heading_fwd = self.waypoint_heading(fwd.position)
            q[Action.MOVE_FORWARD] = 1.0 + d_fwd / self._step + self._turns(fwd.yaw, heading_fwd)
            if heading is not None and heading_fwd is not None:
                path_turns = self._turns(heading, heading_fwd)
        for a in (Action.TURN_LEFT, Action.TURN_RIGHT):
            nxt, _ = self.sim.peek(state, a)
            q[a] = 1.0 + d / self._step + self._turns(nxt.yaw, heading) + path_turns
        return q

    def action(self, state: AgentState) -> int:
        """The best next action (ties: forward, then left, then right); STOP inside the goal radius."""
        q = self.q_values(state)
        if self.with_stop and q[Action.STOP] == 0.0:
            return int(Action.STOP)
        motion = q[: len(_MOTIONS)]
        if not np.isfinite(motion).any():
            return int(Action.STOP) if self.with_stop else int(Action.TURN_LEFT)
        return int(np.argmin(motion))

    def action_probs(self, state: AgentState) -> np.ndarray:
        """Soft labels: uniform over the actions whose Q is within ``tolerance`` of the best one."""
        q = self.q_values(state)
        probs = np.zeros(self.num_actions, dtype=np.float32)
        if self.with_stop and q[Action.STOP] == 0.0:
            probs[Action.STOP] = 1.0
            return probs
        if not np.isfinite(q).any():
            probs[:] = 1.0 / self.num_actions
            return probs
        best = q.min()
        good = q <= best + self.tolerance
        probs[good] = 1.0 / good.sum()
        return probs

    # -- internals -------------------------------------------------------------------------------------
    def _turns(self, yaw: float, heading: float | None) -> float:
        """Turn actions needed to bring ``yaw`` within half a turn of ``heading`` (0 if there is none)."""
        if heading is None:
            return 0.0
        err = abs(wrap_angle(heading - yaw))
        return float(math.ceil(max(0.0, err - 0.5 * self._turn - 1e-6) / self._turn))

    def waypoint(self, xy: tuple[float, float]) -> tuple[float, float] | None:
        """Farthest point down the shortest-path tree from ``xy`` that is in line of sight (None: unreachable)."""
        grid = self.sim.grid
        i, j = grid.world_to_cell(xy)
        rows, cols = grid.free.shape
        if not (0 <= i < rows and 0 <= j < cols):
            return None
        parent = self._goal.parent
        cell = i * cols + j
        if parent[cell] == -9999:
            return None
        chain: list[tuple[float, float]] = []
        for _ in range(self.lookahead):
            nxt = int(parent[cell])
            if nxt == -1:
                chain.append(self._goal.source_xy)
                break
            if nxt < 0:
                break
            chain.append(grid.cell_to_world((nxt // cols, nxt % cols)))
            cell = nxt
        if not chain:
            return self._goal.source_xy
        targets = np.asarray(chain)
        visible = self._visible(np.asarray(xy, dtype=np.float64), targets)
        k = int(np.argmin(visible)) - 1 if not visible.all() else len(chain) - 1
        return chain[max(k, 0)]

    def waypoint_heading(self, xy: tuple[float, float]) -> float | None:
        """Direction (radians) from ``xy`` to its waypoint; None at the goal or where unreachable."""
        w = self.waypoint(xy)
        if w is None:
            return None
        dx, dy = w[0] - xy[0], w[1] - xy[1]
        if dx * dx + dy * dy < 1e-8:
            return None
        return math.atan2(dy, dx)

    def _visible(self, start: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """bool per target: the straight segment from ``start`` stays in free cells (half-cell samples)."""
        length = float(np.max(np.hypot(*(targets - start).T)))
        m = max(2, int(math.ceil(length / (0.5 * self.sim.grid.resolution))) + 1)
        t = np.linspace(0.0, 1.0, m)[None, :, None]
        pts = start[None, None, :] * (1.0 - t) + targets[:, None, :] * t
        return self.sim.grid.are_free(pts).all(axis=1)
