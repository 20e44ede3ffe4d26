"""The evaluation helper: any ``policy(obs, state)`` over an episode list, in-process or in workers."""

from __future__ import annotations

from typing import Any

import pytest

from autonav.envs import PointNavConfig
from autonav.episodes import Episode, generate_episodes
from autonav.evaluation import EvalState, ExpertPolicy, evaluate
from autonav.sim.agent import Action
from autonav.sim.simulator import SimConfig

CFG = PointNavConfig(sim=SimConfig(width=32, height=32), max_steps=120)


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 3, seed=8, bands="easy", episodes_per_scene=3)


class CountingTurner:
    """Turns in place; counts its own steps in ``state.memory`` (stands in for a recurrent hidden state)."""

    def __call__(self, obs: dict[str, Any], state: EvalState) -> int:
        assert state.memory.get("steps", 0) == state.step  # memory starts empty every episode
        state.memory["steps"] = state.step + 1
        return int(Action.TURN_LEFT)


def test_expert_solves_episodes_in_process(episodes: list[Episode]) -> None:
    result = evaluate(ExpertPolicy(goal_radius=0.2), episodes, "pointnav", CFG, record_trajectories=True)
    assert [r.episode_id for r in result.records] == [ep.episode_id for ep in episodes]
    assert all(r.success for r in result.records)
    assert result.summary["success"]["mean"] == 1.0 and result.summary["spl"]["mean"] > 0.85
    assert result.trajectories is not None and len(result.trajectories[episodes[0].episode_id]) == result.records[0].steps + 1


def test_memory_is_per_episode_and_workers_keep_order(episodes: list[Episode]) -> None:
    cfg = PointNavConfig(sim=SimConfig(width=32, height=32), max_steps=5)
    local = evaluate(CountingTurner(), episodes, "pointnav", cfg)
    assert all(r.steps == 5 and not r.success and r.path_length == 0.0 for r in local.records)
    pooled = evaluate(CountingTurner(), episodes, "pointnav", cfg, num_workers=2)
    assert [r.as_dict() for r in pooled.records] == [r.as_dict() for r in local.records]
