import math

import pytest

from autonav.sim.agent import Action, AgentState, step_agent
from autonav.sim.layouts import single_room, two_rooms
from autonav.sim.occupancy import build_occupancy

GRID = build_occupancy(single_room(4.0, 4.0), 0.05, 0.1)  # free for x, y in (0.15, 3.85)


def test_forward_moves_a_quarter_metre_and_turns_ten_degrees():
    s = AgentState(1.0, 1.0, 0.0)
    r = step_agent(s, Action.MOVE_FORWARD, GRID)
    assert not r.collided and math.isclose(r.state.x, 1.25) and math.isclose(r.state.y, 1.0)
    left = step_agent(s, Action.TURN_LEFT, GRID).state
    right = step_agent(s, Action.TURN_RIGHT, GRID).state
    assert math.isclose(left.yaw, math.radians(10)) and math.isclose(right.yaw, -math.radians(10))
    assert (left.x, left.y) == (s.x, s.y)
    back = AgentState(1.0, 1.0, math.radians(175))
    assert math.isclose(step_agent(back, Action.TURN_LEFT, GRID).state.yaw, math.radians(-175))
    assert step_agent(s, Action.STOP, GRID).state == s
    with pytest.raises(ValueError):
        step_agent(s, 7, GRID)


def test_walking_into_a_wall_stops_at_it_and_flags_collision():
    s = AgentState(2.0, 2.0, 0.0)
    flags = []
    for _ in range(12):
        r = step_agent(s, Action.MOVE_FORWARD, GRID)
        flags.append(r.collided)
        s = r.state
        assert GRID.is_free(s.position)
    assert 3.75 < s.x <= 3.85 + 0.05 and math.isclose(s.y, 2.0)
    assert flags[:7] == [False] * 7 and all(flags[-4:])


def test_blocked_step_slides_along_the_wall():
    s = AgentState(3.8, 1.0, math.radians(30))
    r = step_agent(s, Action.MOVE_FORWARD, GRID)
    assert r.collided
    assert r.state.x <= 3.85 + 0.05
    assert math.isclose(r.state.y - s.y, 0.25 * math.sin(math.radians(30)), abs_tol=0.013)


def test_thin_wall_is_never_crossed():
    grid = build_occupancy(two_rooms(door=False), 0.05, 0.1)
    s = AgentState(2.6, 1.0, math.radians(5))
    for _ in range(10):
        s = step_agent(s, Action.MOVE_FORWARD, grid).state
        assert s.x < 2.95
