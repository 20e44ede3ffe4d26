"""PointNav / ImageNav environments: spaces, checkers, reward of AN-Eq. 1, success and termination rules,
episode selection errors, and SB3's SubprocVecEnv with its same-step autoreset."""

from __future__ import annotations

import math
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import autonav.envs  # noqa: F401  (registers the ids)
from autonav.envs import ImageNavConfig, ImageNavEnv, PointNavConfig, PointNavEnv, SensorConfig
from autonav.episodes import Episode, generate_episodes, yaw_to_quaternion
from autonav.errors import EpisodeError
from autonav.sim.agent import Action
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import parse_scene_id

SMALL = SimConfig(width=40, height=40)


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 3, seed=5, episodes_per_scene=3)


def near_goal_episode(base: Episode, offset: float = 0.3) -> Episode:
    """An episode whose start is ``offset`` m from the goal, facing it, with a free straight line between."""
    sim = Simulator(parse_scene_id(base.scene_id))
    gx, gy = base.goal_xy
    for k in range(36):
        yaw = 2 * math.pi * k / 36
        sx, sy = gx - offset * math.cos(yaw), gy - offset * math.sin(yaw)
        line = np.linspace((sx, sy), (gx, gy), 20)
        if sim.grid.are_free(line).all() and sim.geodesic_distance((sx, sy), (gx, gy)) < offset + 0.02:
            return Episode("near", base.scene_id, [sx, sy, 0.0], yaw_to_quaternion(yaw), base.goals, {"difficulty": "easy"})
    raise AssertionError("no free approach to the goal")


def test_registered_and_spaces(episodes: list[Episode]) -> None:
    env = gym.make("autonav/PointNav-v0", config=PointNavConfig(sim=SMALL), split="val", episodes=episodes)
    assert env.action_space == gym.spaces.Discrete(3)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"rgb", "depth", "pointgoal_with_gps_compass"}
    assert obs["rgb"].dtype == np.uint8 and obs["rgb"].shape == (40, 40, 3)
    assert obs["depth"].dtype == np.float32 and obs["depth"].shape == (40, 40, 1)
    assert 0.0 <= obs["depth"].min() and obs["depth"].max() <= 1.0 and obs["depth"].std() > 0
    goal = obs["pointgoal_with_gps_compass"]
    assert goal.dtype == np.float32 and goal.shape == (2,)
    ep = episodes[0]
    assert goal[0] == pytest.approx(math.dist(ep.start_xy, ep.goal_xy), abs=1e-4)
    bearing = math.atan2(ep.goal_xy[1] - ep.start_xy[1], ep.goal_xy[0] - ep.start_xy[0]) - ep.start_yaw
    assert math.cos(goal[1]) == pytest.approx(math.cos(bearing), abs=1e-4)
    assert math.sin(goal[1]) == pytest.approx(math.sin(bearing), abs=1e-4)
    assert info["episode_id"] == ep.episode_id and info["distance_to_goal"] == pytest.approx(ep.info["geodesic_distance"])
    env.close()

    image = gym.make("autonav/ImageNav-v0", config=ImageNavConfig(sim=SMALL), split="val", episodes=episodes)
    assert image.action_space == gym.spaces.Discrete(4)
    obs, _ = image.reset(seed=0)
    assert obs["imagegoal"].shape == (40, 40, 3) and obs["imagegoal"].dtype == np.uint8
    assert not np.array_equal(obs["imagegoal"], obs["rgb"])  # the goal view is not the start view
    image.close()


def test_optional_sensors_and_panorama(episodes: list[Episode]) -> None:
    cfg = ImageNavConfig(sim=SMALL, panorama=True, sensors=SensorConfig(normals=True, prev_action=True))
    env = ImageNavEnv(cfg, "val", episodes)
    obs, _ = env.reset()
    assert obs["rgb"].shape == (40, 160, 3) and obs["depth"].shape == (40, 160, 1) and obs["imagegoal"].shape == (40, 160, 3)
    norms = np.linalg.norm(obs["normals"], axis=-1)
    assert obs["normals"].dtype == np.float32 and np.allclose(norms, 1.0, atol=1e-4)
    assert obs["prev_action"] == 4  # "no action yet"
    obs, *_ = env.step(int(Action.TURN_LEFT))
    assert obs["prev_action"] == int(Action.TURN_LEFT)
    assert env.observation_space.contains(obs)
    env.close()
    with pytest.raises(ValueError, match="hfov = 90"):
        ImageNavConfig(sim=SimConfig(hfov=70.0), panorama=True)


SB3_IMAGE_CAVEATS = (
    r"your observation (space )?(depth|normals) is an image but "
    r"(its `dtype` is \(float32\)|the upper and lower bounds)",
)
"""The SB3 checker's only expected words: it takes every (H, W, C) Box for an image meant for its own CNN,
which wants uint8 in [0, 255]. Depth in [0, 1] and unit normals are float by design (autonav's encoders read
them as they are, SB3's CnnPolicy is never used), so these two caveats are expected; any other is a failure."""


def checker_warnings(env: gym.Env) -> list[str]:
    """Every warning of gymnasium's and SB3's env checkers on ``env``, less the expected SB3 image caveats."""
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    found: list[str] = []
    checks = (("gymnasium", lambda: check_env(env, skip_render_check=True)), ("sb3", lambda: sb3_check_env(env)))
    for name, check in checks:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check()
        for w in caught:
            text = str(w.message)
            if name == "sb3" and any(re.search(p, text) for p in SB3_IMAGE_CAVEATS):
                continue
            found.append(f"{name}: {w.category.__name__}: {text}")
    return found


def test_env_checkers_raise_no_warning(episodes: list[Episode]) -> None:
    sensors = SensorConfig(normals=True, prev_action=True)
    for env in (
        PointNavEnv(PointNavConfig(sensors=sensors), "val"),  # self-sampled episodes
        ImageNavEnv(ImageNavConfig(sim=SimConfig(width=48, height=48)), "val", episodes),
    ):
        assert checker_warnings(env) == [], type(env).__name__
        env.close()


class _SeededByDefault(PointNavEnv):
    """A PointNav env whose reset seeds itself by default: every unseeded reset replays the same episode
    stream, the kind of slip gymnasium's checker reports only as a warning."""

    def reset(self, *, seed: int | None = 0, options: dict | None = None):  # noqa: ANN201 - gymnasium's return
        return super().reset(seed=seed, options=options)


def test_checker_warnings_are_not_swallowed(episodes: list[Episode]) -> None:
    env = _SeededByDefault(PointNavConfig(sim=SMALL), "val", episodes)
    found = checker_warnings(env)
    env.close()
    assert any(w.startswith("gymnasium") and "default seed argument" in w for w in found), found


def test_reward_is_eq1(episodes: list[Episode]) -> None:
    env = PointNavEnv(PointNavConfig(sim=SMALL), "val", episodes)
    _, info = env.reset()
    d0 = info["distance_to_goal"]
    _, reward, terminated, truncated, info = env.step(int(Action.TURN_LEFT))
    assert reward == pytest.approx(-0.01) and isinstance(reward, float)
    assert type(terminated) is bool and type(truncated) is bool and not terminated
    _, reward, _, _, info = env.step(int(Action.MOVE_FORWARD))
    d1 = env.sim.geodesic_distance((env.sim.state.x, env.sim.state.y), episodes[0].goal_xy)
    assert info["distance_to_goal"] == pytest.approx(d1)
    assert reward == pytest.approx(d0 - d1 - 0.01)
    assert info["path_length"] == pytest.approx(0.25, abs=1e-6) or info["collisions"] == 1
    env.close()


def test_success_without_stop(episodes: list[Episode]) -> None:
    ep = near_goal_episode(episodes[0])
    env = PointNavEnv(PointNavConfig(sim=SMALL, reward=autonav.envs.RewardConfig(slack=-0.02, success_bonus=3.0)), "val", [ep])
    _, info = env.reset()
    d0 = info["distance_to_goal"]
    _, reward, terminated, truncated, info = env.step(int(Action.MOVE_FORWARD))
    assert terminated and not truncated and info["success"]
    assert info["distance_to_goal"] < 0.2
    assert reward == pytest.approx(d0 - info["distance_to_goal"] - 0.02 + 3.0)
    assert info["spl"] == pytest.approx(min(1.0, d0 / 0.25))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.close()


def test_success_with_stop(episodes: list[Episode]) -> None:
    ep = near_goal_episode(episodes[0])
    env = PointNavEnv(PointNavConfig(sim=SMALL, use_stop=True), "val", [ep])
    assert env.action_space.n == 4
    env.reset()
    _, _, terminated, _, info = env.step(int(Action.MOVE_FORWARD))
    assert not terminated and info["distance_to_goal"] < 0.2 and not info["success"]  # STOP not called yet
    _, reward, terminated, _, info = env.step(int(Action.STOP))
    assert terminated and info["success"] and reward == pytest.approx(-0.01 + 2.5)
    # STOP far from the goal ends the episode as a failure.
    env.reset(options={"episode": episodes[0]})
    _, reward, terminated, truncated, info = env.step(int(Action.STOP))
    assert terminated and not truncated and not info["success"] and info["spl"] == 0.0
    assert reward == pytest.approx(-0.01)
    env.close()


def test_truncation(episodes: list[Episode]) -> None:
    env = PointNavEnv(PointNavConfig(sim=SMALL, max_steps=3), "val", episodes)
    env.reset()
    flags = [env.step(int(Action.TURN_RIGHT))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    assert env.metrics.steps == 3 and not env.metrics.success
    env.close()


def test_episode_selection_errors(episodes: list[Episode]) -> None:
    env = PointNavEnv(PointNavConfig(sim=SMALL), "val", episodes)
    obs, info = env.reset(options={"episode_id": episodes[2].episode_id})
    assert info["episode_id"] == episodes[2].episode_id
    with pytest.raises(EpisodeError, match="episode 99: not in"):
        env.reset(options={"episode_id": "99"})
    bad = Episode("wall", episodes[0].scene_id, [-5.0, -5.0, 0.0], yaw_to_quaternion(0.0), episodes[0].goals)
    with pytest.raises(EpisodeError, match="episode wall: start position .* inside an obstacle"):
        env.reset(options={"episode": bad})
    env.close()
    with pytest.raises(EpisodeError, match="unknown split"):
        PointNavEnv(split="holdout")
    with pytest.raises(EpisodeError, match="episode file not found"):
        PointNavEnv(split="val", episodes="/nonexistent/eps.json.gz")


def test_sampled_episodes_are_seeded_and_scenes_cached() -> None:
    cfg = PointNavConfig(sim=SMALL, num_scenes=3, episodes_per_scene=2, max_simulators=2)
    env = PointNavEnv(cfg, "train")
    ids = []
    for k in range(5):
        _, info = env.reset(seed=11 if k == 0 else None)
        ids.append((info["scene_id"], round(info["geodesic_distance"], 6)))
        assert math.isfinite(info["geodesic_distance"]) and info["geodesic_distance"] >= 1.5
        assert len(env._sims) <= 2
    _, info = env.reset(seed=11)
    assert (info["scene_id"], round(info["geodesic_distance"], 6)) == ids[0]
    assert ids[0][0] == ids[1][0]  # two episodes per scene before moving on
    env.close()


@pytest.mark.slow
def test_subproc_vec_env_same_step_autoreset(episodes: list[Episode]) -> None:
    from functools import partial

    from stable_baselines3.common.vec_env import SubprocVecEnv

    make = partial(PointNavEnv, PointNavConfig(sim=SimConfig(width=32, height=32), max_steps=3), "val", episodes)
    vec = SubprocVecEnv([make, make], start_method="spawn")  # spawn: pickles env_fn like the default, starts faster
    try:
        obs = vec.reset()
        assert obs["rgb"].shape == (2, 32, 32, 3) and obs["pointgoal_with_gps_compass"].shape == (2, 2)
        turn = np.full(2, int(Action.TURN_LEFT))
        for _ in range(2):
            _, rewards, dones, infos = vec.step(turn)
            assert not dones.any() and np.allclose(rewards, -0.01)
        obs, rewards, dones, infos = vec.step(turn)
        assert dones.all()
        for info in infos:
            # SB3 resets in the same step: the final metrics must already be in this info.
            assert info["TimeLimit.truncated"] and info["steps"] == 3 and not info["success"]
            assert info["terminal_observation"]["rgb"].shape == (32, 32, 3)
        # The returned observation is the first of the next episode (a fresh start: prev goal restored).
        assert np.allclose(obs["pointgoal_with_gps_compass"][:, 0], math.dist(episodes[1].start_xy, episodes[1].goal_xy), atol=1e-4)
    finally:
        vec.close()
