"""ImageNav's optional goal depth (``imagegoal_depth``): off by default, normalised like ``depth``, rendered
at the goal pose (stitched like the views with a panorama), and still a valid gymnasium env."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from autonav.envs import ImageNavConfig, ImageNavEnv
from autonav.envs.imagenav import IMAGEGOAL_DEPTH_KEY, IMAGEGOAL_KEY, stitch_panorama
from autonav.episodes import Episode, generate_episodes
from autonav.sim.agent import Action, AgentState
from autonav.sim.simulator import SimConfig

TINY = SimConfig(width=16, height=16)


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 2, seed=3, episodes_per_scene=2, sim_config=TINY)


def test_default_has_no_goal_depth(episodes: list[Episode]) -> None:
    env = ImageNavEnv(ImageNavConfig(sim=TINY), "val", episodes)
    obs, _ = env.reset()
    assert IMAGEGOAL_DEPTH_KEY not in obs and IMAGEGOAL_DEPTH_KEY not in env.observation_space.spaces
    assert env.goal_depth is None
    env.close()


def test_goal_depth_matches_a_render_at_the_goal_pose(episodes: list[Episode]) -> None:
    env = ImageNavEnv(ImageNavConfig(sim=TINY, goal_depth=True), "val", episodes)
    obs, _ = env.reset(options={"episode_index": 0})
    goal = obs[IMAGEGOAL_DEPTH_KEY]
    assert goal.dtype == np.float32 and goal.shape == (16, 16, 1)
    assert env.observation_space.contains(obs)
    ep = episodes[0]
    assert env.sim is not None
    frame = env.sim.render_at(AgentState(*ep.goal_xy, ep.goal_image_yaw))
    np.testing.assert_array_equal(goal, np.clip(frame.depth / TINY.far, 0, 1).astype(np.float32)[..., None])
    np.testing.assert_array_equal(obs[IMAGEGOAL_KEY], frame.rgb)
    # The same normalisation as the agent's own depth sensor: standing at the goal pose, the two agree.
    env.sim.set_state(AgentState(*ep.goal_xy, ep.goal_image_yaw))
    np.testing.assert_array_equal(env._observe()["depth"], goal)
    # Fixed over the episode.
    obs2, *_ = env.step(int(Action.TURN_LEFT))
    np.testing.assert_array_equal(obs2[IMAGEGOAL_DEPTH_KEY], goal)
    env.close()


def test_goal_depth_panorama(episodes: list[Episode]) -> None:
    env = ImageNavEnv(ImageNavConfig(sim=TINY, panorama=True, goal_depth=True), "val", episodes)
    obs, _ = env.reset(options={"episode_index": 1})
    assert obs[IMAGEGOAL_DEPTH_KEY].shape == (16, 64, 1) == obs["depth"].shape
    ep = episodes[1]
    assert env.sim is not None
    rgb, depth = stitch_panorama(env.sim.render_panorama(AgentState(*ep.goal_xy, ep.goal_image_yaw)))
    np.testing.assert_array_equal(obs[IMAGEGOAL_DEPTH_KEY][..., 0], np.clip(depth / TINY.far, 0, 1).astype(np.float32))
    np.testing.assert_array_equal(obs[IMAGEGOAL_KEY], rgb)
    env.close()


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_check_env_with_goal_depth(episodes: list[Episode]) -> None:
    from gymnasium.utils.env_checker import check_env

    env = ImageNavEnv(ImageNavConfig(sim=TINY, goal_depth=True), "val", episodes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    env.close()
