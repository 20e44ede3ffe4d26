"""Batched evaluation: the episode-queue env wrapper (plays what it is handed, then idles) and
``evaluate_batched``, which must score every episode exactly as the one-env-at-a-time loop does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autonav.envs import PointNavConfig, PointNavEnv
from autonav.envs.episode_queue import EpisodeQueueEnv
from autonav.evaluation import EpisodeSlots, SlotQueues
from autonav.retrain.agent import load_agent
from autonav.retrain.evaluate import evaluate_agent, make_episodes, task_config
from autonav.sim.simulator import SimConfig
from test_eval import tiny_agent, tiny_config

pytestmark = pytest.mark.slow  # many evaluations in worker processes: skipped by scripts/test.sh --fast


def test_queue_env_plays_the_assigned_episode_then_idles() -> None:
    config = PointNavConfig(sim=SimConfig(width=32, height=32), max_steps=5)
    episode = make_episodes("test", 1, 0, tiny_config().sim)[0]
    env = EpisodeQueueEnv(PointNavEnv(config, "test"))
    with pytest.raises(RuntimeError, match="no episode assigned"):
        env.reset()
    env.assign(episode)
    obs, info = env.reset()
    assert not env.idle and info["episode_id"] == episode.episode_id
    done, steps = False, 0
    while not done:
        obs, _, terminated, truncated, info = env.step(1)  # turning never reaches the goal: truncated at 5
        done, steps = terminated or truncated, steps + 1
    assert steps == 5 and len(info["trajectory"]) == 6  # the start pose and one per step
    idle_obs, idle_info = env.reset()  # nothing pending: idle, the last observation again
    assert env.idle and idle_info == {"idle": True}
    np.testing.assert_array_equal(idle_obs["rgb"], obs["rgb"])
    obs2, reward, terminated, truncated, info = env.step(0)
    assert (reward, terminated, truncated, info) == (0.0, False, False, {"idle": True})
    with pytest.raises(TypeError, match="Episode"):
        env.assign("not an episode")  # type: ignore[arg-type]
    env.close()


def test_slot_queues_keep_runs_contiguous_and_steal_from_the_longest() -> None:
    queues = SlotQueues(7, 2)  # runs [0, 1, 2, 3] and [4, 5, 6]
    assert [queues.next(0), queues.next(1)] == [0, 4]
    assert [queues.next(1), queues.next(1), queues.next(1)] == [5, 6, 3]  # run 1 used up: the end of run 0
    assert [queues.next(0), queues.next(0), queues.next(0)] == [1, 2, None]


def test_episode_slots_hand_each_env_one_episode_ahead() -> None:
    class FakeVec:  # records what each slot's queue env is handed
        def __init__(self) -> None:
            self.handed: list[tuple[int, str | None]] = []

        def env_method(self, name: str, episode: str | None, indices: list[int]) -> None:
            assert name == "assign"
            self.handed.append((indices[0], episode))

    vec, started = FakeVec(), []
    slots = EpisodeSlots(vec, 2, 3, lambda index: f"ep{index}")  # runs [0, 1] and [2]
    assert vec.handed == [(0, "ep0"), (1, "ep2")] and slots.playing == [0, 2]  # before the first reset
    slots.start(lambda slot, index: started.append((slot, index)))
    assert started == [(0, 0), (1, 2)]
    assert vec.handed[2:] == [(0, "ep1"), (1, None)]  # slot 1's run is used up: it idles after ep2
    assert slots.finish(1, lambda slot, index: started.append((slot, index))) == 2
    assert slots.playing == [0, None] and slots.active
    assert slots.finish(0, lambda slot, index: started.append((slot, index))) == 0
    assert started[-1] == (0, 1) and vec.handed[-1] == (0, None)
    assert slots.finish(0, lambda slot, index: started.append((slot, index))) == 1
    assert not slots.active and len(started) == 3


@pytest.mark.parametrize("temperature", [0.0, 1.0])
def test_batched_evaluation_scores_every_episode_as_the_serial_loop(tmp_path: Path, temperature: float) -> None:
    agent = load_agent(tiny_agent(tmp_path))
    config = tiny_config()
    episodes = make_episodes("test", 7, 0, config.sim)  # more episodes than envs: slots are reused and steal
    task = task_config(config.sim, config.retrain)
    serial = evaluate_agent(agent, episodes, task, temperature=temperature, workers=0, record_trajectories=True)
    batched = evaluate_agent(agent, episodes, task, temperature=temperature, workers=0, envs=3,
                             record_trajectories=True)
    assert [r.as_dict() for r in batched.records] == [r.as_dict() for r in serial.records]
    assert [r.episode_id for r in batched.records] == [e.episode_id for e in episodes]
    assert batched.trajectories == serial.trajectories


def test_batched_evaluation_in_worker_processes(tmp_path: Path) -> None:
    agent = load_agent(tiny_agent(tmp_path))
    config = tiny_config()
    episodes = make_episodes("test", 4, 0, config.sim)
    task = task_config(config.sim, config.retrain)
    serial = evaluate_agent(agent, episodes, task, temperature=1.0, workers=0)
    shared = evaluate_agent(agent, episodes, task, temperature=1.0, workers=2, envs=4)
    assert [r.as_dict() for r in shared.records] == [r.as_dict() for r in serial.records]


@pytest.mark.parametrize("workers", [0, 2])
def test_pipelined_env_groups_score_every_episode_as_the_serial_loop(tmp_path: Path, workers: int) -> None:
    # Two groups stepped in turn (one acting while the other renders), sampled actions, more episodes
    # than envs: the per-slot samplers make the records those of the serial loop.
    agent = load_agent(tiny_agent(tmp_path))
    config = tiny_config()
    episodes = make_episodes("test", 7, 0, config.sim)
    task = task_config(config.sim, config.retrain)
    serial = evaluate_agent(agent, episodes, task, temperature=1.0, workers=0, record_trajectories=True)
    grouped = evaluate_agent(agent, episodes, task, temperature=1.0, workers=workers, envs=4, groups=2,
                             record_trajectories=True)
    assert [r.as_dict() for r in grouped.records] == [r.as_dict() for r in serial.records]
    assert grouped.trajectories == serial.trajectories


def test_eval_refuses_a_negative_env_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from autonav.cli import main

    code = main(["eval", "--checkpoint", str(tiny_agent(tmp_path)), "--envs", "-1", "--out", str(tmp_path / "r.json"),
                 "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--envs" in err and "Traceback" not in err
    assert not (tmp_path / "r.json").exists()
