import math

import numpy as np

from autonav.sim.agent import Action, AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.layouts import two_rooms
from autonav.sim.simulator import Simulator


def _run(sim, expert, state, max_steps=400):
    sim.set_state(state)
    for _ in range(max_steps):
        a = expert.action(sim.state)
        if a == Action.STOP:
            return True
        sim.step(a)
    return False


def test_expert_walks_through_the_door_nearly_optimally():
    sim = Simulator(two_rooms(door=True))
    goal = (4.5, 1.0)
    expert = ShortestPathExpert(sim, goal, goal_radius=0.2)
    start = AgentState(1.5, 1.0, math.pi)  # facing away from the door
    geo = sim.geodesic_distance(start.position, goal)
    sim.set_state(start)
    walked = 0.0
    for _ in range(200):
        a = expert.action(sim.state)
        if a == Action.STOP:
            break
        before = sim.state
        sim.step(a)
        walked += math.dist(before.position, sim.state.position)
    assert a == Action.STOP and sim.geodesic_distance(sim.state.position, goal) < 0.2
    assert geo - 0.2 <= walked <= 1.05 * geo


def test_expert_reaches_goals_from_off_path_poses():
    sim = Simulator(80003)
    rng = np.random.default_rng(0)
    for _ in range(6):
        goal = sim.sample_navigable_point(rng)
        expert = ShortestPathExpert(sim, goal)
        x, y = sim.sample_navigable_point(rng)
        # Wander randomly first (states the expert would never visit), then let it take over.
        sim.set_state(AgentState(x, y, float(rng.uniform(-math.pi, math.pi))))
        for _ in range(15):
            sim.step(int(rng.integers(3)))
        assert _run(sim, expert, sim.state)
        assert sim.geodesic_distance(sim.state.position, goal) < 0.2


def test_action_probs_are_soft_labels_consistent_with_action():
    sim = Simulator(80001)
    rng = np.random.default_rng(1)
    goal = sim.sample_navigable_point(rng)
    expert = ShortestPathExpert(sim, goal)
    no_stop = ShortestPathExpert(sim, goal, with_stop=False)
    saw_soft = False
    for _ in range(40):
        x, y = sim.sample_navigable_point(rng)
        s = AgentState(x, y, float(rng.uniform(-math.pi, math.pi)))
        p = expert.action_probs(s)
        assert p.shape == (4,) and math.isclose(float(p.sum()), 1.0, rel_tol=1e-6)
        assert p[expert.action(s)] > 0
        assert no_stop.action_probs(s).shape == (3,)
        saw_soft |= (p > 0).sum() > 1
    assert saw_soft  # some random poses have two near-optimal actions
    assert expert.action(AgentState(goal[0], goal[1], 0.0)) == Action.STOP


def test_expert_facing_away_in_open_space_labels_both_turns():
    sim = Simulator(two_rooms(door=True))
    expert = ShortestPathExpert(sim, (2.5, 1.0))
    p = expert.action_probs(AgentState(1.0, 1.0, math.pi))
    assert p[Action.TURN_LEFT] > 0 and p[Action.TURN_RIGHT] > 0 and p[Action.MOVE_FORWARD] == 0


def test_unreachable_goal_gives_stop():
    sim = Simulator(two_rooms(door=False))
    expert = ShortestPathExpert(sim, (4.5, 1.0))
    s = AgentState(1.5, 1.0, 0.0)
    assert math.isinf(expert.distance(s.position))
    assert expert.action(s) == Action.STOP
