"""The DQN's environment: ImageNav seen only through images, rewarded by the SCNN (or by the oracle).

:class:`SiameseRewardEnv` wraps an :class:`autonav.envs.ImageNavEnv` (no STOP; success as soon as the
simulator finds the agent inside the success radius) and changes two things:

* **the observation** is one uint8 ``[2C, H, W]`` array, the current view's channels and then the goal
  picture's (:func:`pack_observation`). Nothing else of the env's observation passes: no
  ``pointgoal_with_gps_compass``, no previous action, whatever sensors the inner env has. Depth, where read,
  is quantised as :class:`autonav.envs.sb3_ready.SB3ImageObservations` does (``round(255 d)``).
* **the reward** replaces the env's. With ``d`` the reward model's distance of this step's view to the goal
  (:class:`LearnedDistance`: the SCNN's dissimilarity d̂ of the view and the goal picture;
  :class:`OracleDistance`: the simulator's geodesic distance)::

      r_t = 1 / max(d, 1 / max_reward)   when d <= threshold     (SR-Eq. 4 for d̂, SR-Eq. 3 for the oracle)
      r_t = 0                            otherwise               (the seed's Table 4 threshold)

  plus ``success_reward`` on the step the simulator reports success (see
  :class:`~autonav.siamese.config.RewardModelConfig`). The oracle's threshold is infinite: the true distance
  needs no guard against far-away look-alikes.

Termination, truncation and success are the inner env's; ``info`` keeps its metrics and gains ``distance``
(the ``d`` above) and ``reward_model``. SB3 never hands ``info`` to the policy.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from autonav.envs.imagenav import IMAGEGOAL_DEPTH_KEY, IMAGEGOAL_KEY
from autonav.errors import CheckpointError, ConfigError
from autonav.siamese.config import RewardModelConfig, check_threshold
from autonav.siamese.networks import SiameseNet, embedding_size, images_to_input, pair_distance

VIEW_KEYS: dict[str, tuple[str, ...]] = {"rgb": ("rgb",), "rgbd": ("rgb", "depth")}
GOAL_KEYS: dict[str, tuple[str, ...]] = {"rgb": (IMAGEGOAL_KEY,), "rgbd": (IMAGEGOAL_KEY, IMAGEGOAL_DEPTH_KEY)}


def _uint8_depth(depth: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(np.asarray(depth, dtype=np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


def pack_observation(obs: dict[str, Any], inputs: str) -> np.ndarray:
    """The DQN's observation of an env observation: uint8 ``[2C, H, W]`` = view then goal (module docstring)."""
    parts = []
    for keys in (VIEW_KEYS[inputs], GOAL_KEYS[inputs]):
        for key in keys:
            if key not in obs:
                raise ConfigError(f"observation: the DQN reads {key!r} ({inputs} views and goal pictures), which "
                                  f"the env does not give (it gives {sorted(obs)}); enable that sensor")
            value = np.asarray(obs[key])
            value = value if value.dtype == np.uint8 else _uint8_depth(value)
            parts.append(value.reshape(value.shape[0], value.shape[1], -1))
    return np.ascontiguousarray(np.concatenate(parts, axis=-1).transpose(2, 0, 1))


def view_input(obs: dict[str, Any], keys: tuple[str, ...]) -> torch.Tensor:
    """One view (``keys[0]`` RGB, ``keys[1]`` depth if any) as the SCNN's float ``[1, C, H, W]`` input."""
    rgb = np.asarray(obs[keys[0]])[None]
    depth = np.asarray(obs[keys[1]])[None] if len(keys) > 1 else None
    return images_to_input(rgb, depth)


class DistanceModel(Protocol):
    """What the reward reads: a distance of the current view to the goal, reset at each episode."""

    name: str
    threshold: float

    def begin(self, env: gym.Env, obs: dict[str, Any]) -> None:
        """A new episode starts with ``obs``."""

    def distance(self, env: gym.Env, obs: dict[str, Any], info: dict[str, Any]) -> float:
        """The distance after a step that observed ``obs``."""


class LearnedDistance:
    """The SCNN's dissimilarity d̂ of the view and the goal picture (the goal's embedding once per episode)."""

    name = "learned"

    def __init__(self, scnn: SiameseNet, spec: dict[str, Any], threshold: float, image_size: tuple[int, int],
                 inputs: str, where: str = "the SCNN") -> None:
        self.scnn = scnn.eval()
        self.threshold = check_threshold(threshold)
        self.view_keys, self.goal_keys = VIEW_KEYS[inputs], GOAL_KEYS[inputs]
        check_embedding(scnn, spec, image_size, inputs, where)
        self._goal: torch.Tensor | None = None

    def begin(self, env: gym.Env, obs: dict[str, Any]) -> None:
        with torch.no_grad():
            self._goal = self.scnn.embed(view_input(obs, self.goal_keys))

    def distance(self, env: gym.Env, obs: dict[str, Any], info: dict[str, Any]) -> float:
        assert self._goal is not None, "begin() first"
        with torch.no_grad():
            return float(pair_distance(self.scnn.embed(view_input(obs, self.view_keys)), self._goal)[0])


class OracleDistance:
    """The simulator's geodesic distance to the goal, as the env's metrics carry it (the oracle)."""

    name = "oracle"
    threshold = math.inf

    def begin(self, env: gym.Env, obs: dict[str, Any]) -> None:
        pass

    def distance(self, env: gym.Env, obs: dict[str, Any], info: dict[str, Any]) -> float:
        return float(info["distance_to_goal"])


def check_embedding(scnn: SiameseNet, spec: dict[str, Any], image_size: tuple[int, int], inputs: str,
                    where: str) -> None:
    """The SCNN must embed the frames this wrapper feeds it into the embedding it was trained to give.

    Why: the seed's backbone is all convolutions, so it runs on frames of any size and would silently
    produce a longer or shorter embedding whose distances mean nothing; an architecture backbone fails
    inside its linear layer instead. Both are one :class:`CheckpointError` here.
    """
    channels = {"rgb": 3, "rgbd": 4}[inputs]
    trained = int(spec["embed_dim"])
    if int(spec["in_channels"]) != channels:
        raise CheckpointError(f"{where}: the SCNN reads {spec['in_channels']}-channel images, but the DQN's reward "
                              f"wrapper feeds it {channels}-channel {inputs} frames; retrain the scnn stage with "
                              f"siamese.scnn.input: {inputs}")
    try:
        fed = embedding_size(scnn, {**spec, "in_channels": channels}, image_size)
    except (RuntimeError, ValueError):
        fed = None
    if fed != trained:
        got = f"into {fed} values" if fed is not None else "not at all (its encoder is built for one size)"
        raise CheckpointError(f"{where}: embedding size mismatch: the SCNN embeds its {list(spec['image_size'])} "
                              f"training images into {trained} values, but the DQN's reward wrapper feeds it "
                              f"{list(image_size)} frames, which it embeds {got}; retrain the scnn stage at "
                              "this sim size")


class SiameseRewardEnv(gym.Wrapper):
    """ImageNav with the packed image observation and the reward of the module docstring."""

    def __init__(self, env: gym.Env, model: DistanceModel, reward: RewardModelConfig, inputs: str = "rgb") -> None:
        super().__init__(env)
        inner = env.observation_space
        if not isinstance(inner, spaces.Dict) or IMAGEGOAL_KEY not in inner.spaces:
            raise ConfigError("SiameseRewardEnv: needs an ImageNav env (its observation has no 'imagegoal')")
        if getattr(env.unwrapped.config, "use_stop", False):
            raise ConfigError("SiameseRewardEnv: the seed's DQN has three actions (forward, left, right); build the "
                              "ImageNav env with use_stop: false")
        self.model, self.reward_config, self.inputs = model, reward, inputs
        h, w = inner[IMAGEGOAL_KEY].shape[:2]
        channels = {"rgb": 3, "rgbd": 4}[inputs]
        self.observation_space = spaces.Box(0, 255, (2 * channels, h, w), np.uint8)
        self.action_space = env.action_space
        self._max_steps = int(env.unwrapped.config.max_steps)
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._steps = 0
        self.model.begin(self.env, obs)
        return pack_observation(obs, self.inputs), info

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        d = self.model.distance(self.env, obs, info)
        reward = shaped_reward(d, self.model.threshold, self.reward_config.max_reward)
        if terminated and bool(info.get("success")):
            reward += success_reward(self.reward_config, self._max_steps - self._steps)
        info = {**info, "distance": d, "reward_model": self.model.name}
        return pack_observation(obs, self.inputs), float(reward), bool(terminated), bool(truncated), info


def shaped_reward(distance: float, threshold: float, max_reward: float) -> float:
    """``1 / max(d, 1 / max_reward)`` when ``d <= threshold``, else 0 (SR-Eq. 4 with the Table 4 threshold)."""
    if not distance <= threshold:  # also refuses NaN
        return 0.0
    return 1.0 / max(float(distance), 1.0 / max_reward)


def success_reward(config: RewardModelConfig, steps_left: int) -> float:
    """The one-off reward of the success step (:class:`~autonav.siamese.config.RewardModelConfig`)."""
    if config.success_reward is not None:
        return float(config.success_reward)
    return config.max_reward * max(steps_left, 0)


__all__ = ["DistanceModel", "GOAL_KEYS", "LearnedDistance", "OracleDistance", "SiameseRewardEnv", "VIEW_KEYS",
           "check_embedding", "pack_observation", "shaped_reward", "success_reward", "view_input"]
