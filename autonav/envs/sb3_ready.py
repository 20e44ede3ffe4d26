"""SB3-ready observations: every image key a uint8 ``H x W x C`` Box in [0, 255], so SB3's ``check_env`` is silent.

autonav's own encoders read ``depth`` (and ``normals``, ``imagegoal_depth``) as float32, the way the
environments return them. SB3 takes every 3-d Box for an image: a float one is neither normalised nor
transposed by its policies, and ``check_env`` warns twice per key. :class:`SB3ImageObservations` quantises
those keys to uint8 (depth: ``round(255 * d)``, a step of ``far / 255`` metres, 3.9 cm at the default 10 m;
normals: ``round(255 * (n + 1) / 2)``); SB3's ``preprocess_obs`` divides them by 255 again, and
:class:`~autonav.rl.SearchedEncoderExtractor` maps normals back to [-1, 1], so the encoder gets its usual
input up to the quantisation. The registered ids ``autonav/PointNav-SB3-v0`` and ``autonav/ImageNav-SB3-v0``
are the two environments wrapped; the ImageNav one observes the goal's depth as well by default, since the
extractor embeds the goal with the same RGB-D encoder as the view.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from autonav.envs.config import ImageNavConfig, PointNavConfig
from autonav.episodes import Episode

#: Float image keys and the affine map ``(value - low) / (high - low)`` that takes them to [0, 1].
FLOAT_IMAGE_RANGES: dict[str, tuple[float, float]] = {
    "depth": (0.0, 1.0),
    "imagegoal_depth": (0.0, 1.0),
    "normals": (-1.0, 1.0),
}


class SB3ImageObservations(gym.ObservationWrapper):
    """Quantise the float image keys of a navigation env to uint8 ``H x W x C`` (see the module docstring)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, spaces.Dict):
            raise TypeError(f"SB3ImageObservations needs a Dict observation space, got {env.observation_space}")
        converted = {}
        for key, space in env.observation_space.spaces.items():
            if key in FLOAT_IMAGE_RANGES and isinstance(space, spaces.Box) and space.dtype != np.uint8:
                converted[key] = spaces.Box(0, 255, space.shape, np.uint8)
        self._keys = tuple(converted)
        self.observation_space = spaces.Dict({**env.observation_space.spaces, **converted})

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        out = dict(observation)
        for key in self._keys:
            low, high = FLOAT_IMAGE_RANGES[key]
            unit = (np.asarray(observation[key], dtype=np.float32) - low) / (high - low)
            out[key] = np.rint(np.clip(unit, 0.0, 1.0) * 255.0).astype(np.uint8)
        return out


def make_pointnav(
    config: PointNavConfig | None = None,
    split: str = "train",
    episodes: str | Path | Sequence[Episode] | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """``autonav/PointNav-SB3-v0``: :class:`~autonav.envs.PointNavEnv` with uint8 image observations."""
    from autonav.envs.pointnav import PointNavEnv

    return SB3ImageObservations(PointNavEnv(config, split, episodes, render_mode))


def make_imagenav(
    config: ImageNavConfig | None = None,
    split: str = "train",
    episodes: str | Path | Sequence[Episode] | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """``autonav/ImageNav-SB3-v0``: :class:`~autonav.envs.ImageNavEnv` with uint8 image observations; without
    a ``config`` it also observes ``imagegoal_depth``, which the extractor's RGB-D goal embedding needs."""
    from autonav.envs.imagenav import ImageNavEnv

    config = config if config is not None else ImageNavConfig(goal_depth=True)
    return SB3ImageObservations(ImageNavEnv(config, split, episodes, render_mode))
