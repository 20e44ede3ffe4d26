"""Gymnasium navigation tasks on the embedded simulator; importing this package registers them.

    import gymnasium as gym
    env = gym.make("autonav.envs:autonav/PointNav-v0", split="val")   # no import needed

    import autonav.envs  # noqa: F401  (registers the ids)
    env = gym.make("autonav/PointNav-v0", split="val")

gymnasium 1.x has no plugin entry points any more (0.26-0.29's ``gymnasium.envs`` group was removed in
1.0), so ``gym.make`` finds third-party ids through the ``"module:id"`` form, which imports the module
first. Importing this package is cheap: it registers the ids by their entry-point strings and loads the
environment classes (PyBullet, the simulator) only when one is built or named, so :func:`register_envs`
may run from anywhere (``import autonav``) without slowing it down.

``SB3ImageObservations`` (``autonav/PointNav-SB3-v0``, ``autonav/ImageNav-SB3-v0``) is the variant for
stable-baselines3: every image key uint8 ``H x W x C``, as SB3's checker and image policies expect.

The environments enforce their own step limit (``max_steps`` in the config), so they are registered
without gymnasium's ``TimeLimit`` wrapper.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.utils.lazy import lazy_getattr

if TYPE_CHECKING:
    from autonav.envs.base import NavEnv, polar_goal
    from autonav.envs.config import ImageNavConfig, NavTaskConfig, PointNavConfig, RewardConfig, SensorConfig
    from autonav.envs.imagenav import IMAGEGOAL_KEY, ImageNavEnv
    from autonav.envs.pointnav import POINTGOAL_KEY, PointNavEnv
    from autonav.envs.sb3_ready import SB3ImageObservations

ENV_IDS: dict[str, str] = {
    "autonav/PointNav-v0": "autonav.envs.pointnav:PointNavEnv",
    "autonav/ImageNav-v0": "autonav.envs.imagenav:ImageNavEnv",
    "autonav/PointNav-SB3-v0": "autonav.envs.sb3_ready:make_pointnav",
    "autonav/ImageNav-SB3-v0": "autonav.envs.sb3_ready:make_imagenav",
}
"""The ``-SB3`` ids are the same tasks with uint8 image observations (:class:`SB3ImageObservations`), on
which SB3's ``check_env`` is silent; the plain ids keep float depth for autonav's own encoders."""


def register_envs() -> None:
    """Register :data:`ENV_IDS` with gymnasium (idempotent; imports no environment code)."""
    import gymnasium as gym

    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


register_envs()

_EXPORTS: dict[str, str] = {
    "IMAGEGOAL_KEY": "autonav.envs.imagenav",
    "ImageNavConfig": "autonav.envs.config",
    "ImageNavEnv": "autonav.envs.imagenav",
    "NavEnv": "autonav.envs.base",
    "NavTaskConfig": "autonav.envs.config",
    "POINTGOAL_KEY": "autonav.envs.pointnav",
    "PointNavConfig": "autonav.envs.config",
    "PointNavEnv": "autonav.envs.pointnav",
    "RewardConfig": "autonav.envs.config",
    "SB3ImageObservations": "autonav.envs.sb3_ready",
    "SensorConfig": "autonav.envs.config",
    "polar_goal": "autonav.envs.base",
}
__getattr__ = lazy_getattr(__name__, _EXPORTS)

__all__ = ["ENV_IDS", "register_envs", *sorted(_EXPORTS)]
