"""Closed loop, not just the BC loss: a blind policy cloned at a tiny budget must walk toward the goal in an
open room (the compass alone leads there), instead of spinning in place as the copycat policy did."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from autonav.envs.base import polar_goal
from autonav.policy import NO_ACTION, Demonstration, encode_pointgoal
from autonav.policy.demos import DemoSet
from autonav.retrain import BCTrainer, RetrainBCConfig
from autonav.retrain.agent import new_policy
from autonav.sim.agent import AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.layouts import single_room
from autonav.sim.simulator import SimConfig, Simulator

pytestmark = pytest.mark.slow  # a BC training in closed loop: skipped by scripts/test.sh --fast

FEATURE_DIM = 8  # a blind agent's feature is a constant; zeros stand in for it
GOAL_RADIUS = 0.2


def _episode(sim: Simulator, rng: np.random.Generator) -> tuple[AgentState, tuple[float, float]]:
    while True:
        start, goal = sim.sample_navigable_point(rng), sim.sample_navigable_point(rng)
        if math.dist(start, goal) > 2.0:
            return AgentState(start[0], start[1], float(rng.uniform(-math.pi, math.pi))), goal


def _demonstration(sim: Simulator, start: AgentState, goal: tuple[float, float], max_steps: int) -> Demonstration:
    sim.set_state(start)
    expert = ShortestPathExpert(sim, goal, GOAL_RADIUS, with_stop=False)
    goals, actions, labels = [], [], []
    for _ in range(max_steps):
        state = sim.state
        if math.dist(state.position, goal) < GOAL_RADIUS:
            break
        label = expert.action_probs(state).astype(np.float32)
        goals.append(polar_goal(state.position, state.yaw, goal))
        actions.append(int(np.argmax(label)))
        labels.append(label)
        sim.step(actions[-1])
    n = len(actions)
    return Demonstration(observation=np.zeros((n, FEATURE_DIM), np.float32), goal=np.stack(goals),
                         action=np.asarray(actions, np.int64), label=np.stack(labels))


@torch.no_grad()
def _final_distance(policy: torch.nn.Module, sim: Simulator, start: AgentState, goal: tuple[float, float],
                    max_steps: int) -> tuple[float, float]:
    """Geodesic distance left after the policy's walk, and the path it walked."""
    sim.set_state(start)
    hidden = policy.initial_hidden(1)
    prev, mask, walked = torch.tensor([NO_ACTION]), torch.zeros(1), 0.0
    for _ in range(max_steps):
        state = sim.state
        if math.dist(state.position, goal) < GOAL_RADIUS:
            break
        g = encode_pointgoal(torch.from_numpy(polar_goal(state.position, state.yaw, goal))[None])
        out = policy.act(torch.zeros(1, FEATURE_DIM), g, prev, hidden, mask, deterministic=True)
        hidden, prev, mask = out.hidden, out.action, torch.ones(1)
        sim.step(int(out.action))
        walked += math.dist(state.position, sim.state.position)
    return sim.geodesic_distance(sim.state.position, goal), walked


def test_blind_bc_policy_walks_to_the_goal_in_an_open_room(tmp_path: Path) -> None:
    sim = Simulator(single_room(6.0, 6.0), SimConfig(width=32, height=32))
    rng = np.random.default_rng(0)
    demos = [_demonstration(sim, *_episode(sim, rng), max_steps=80) for _ in range(48)]
    policy = new_policy(FEATURE_DIM, 32, seed=0, action_embed_dim=0)
    config = RetrainBCConfig(iterations=250, chunk_len=8, lanes=8, lr=3e-3, checkpoint_every=250, log_every=50)
    BCTrainer(policy, DemoSet(demos, np.zeros(len(demos), np.int64)), config, 0, tmp_path, progress=False).run()
    policy.eval()

    starts, finals, walked = [], [], []
    for _ in range(12):
        start, goal = _episode(sim, rng)
        starts.append(sim.geodesic_distance(start.position, goal))
        final, path = _final_distance(policy, sim, start, goal, max_steps=80)
        finals.append(final)
        walked.append(path)
    assert np.mean(walked) > 1.0, f"the policy barely moved ({np.mean(walked):.2f} m): spinning in place"
    assert np.mean(finals) < 0.4 * np.mean(starts), (np.mean(starts), np.mean(finals))
    sim.close()
