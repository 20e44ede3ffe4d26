"""Gymnasium navigation tasks on the embedded simulator; importing this module registers them.

    import gymnasium as gym
    import autonav.envs  # noqa: F401  (registers the ids)
    env = gym.make("autonav/PointNav-v0", split="val")

The environments enforce their own step limit (``max_steps`` in the config), so they are registered
without gymnasium's ``TimeLimit`` wrapper.
"""

from __future__ import annotations

import gymnasium as gym

from autonav.envs.base import NavEnv, polar_goal
from autonav.envs.config import ImageNavConfig, NavTaskConfig, PointNavConfig, RewardConfig, SensorConfig
from autonav.envs.imagenav import IMAGEGOAL_KEY, ImageNavEnv
from autonav.envs.pointnav import POINTGOAL_KEY, PointNavEnv

ENV_IDS: dict[str, str] = {
    "autonav/PointNav-v0": "autonav.envs.pointnav:PointNavEnv",
    "autonav/ImageNav-v0": "autonav.envs.imagenav:ImageNavEnv",
}


def _register() -> None:
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


_register()

__all__ = [
    "ENV_IDS",
    "IMAGEGOAL_KEY",
    "ImageNavConfig",
    "ImageNavEnv",
    "NavEnv",
    "NavTaskConfig",
    "POINTGOAL_KEY",
    "PointNavConfig",
    "PointNavEnv",
    "RewardConfig",
    "SensorConfig",
    "polar_goal",
]
