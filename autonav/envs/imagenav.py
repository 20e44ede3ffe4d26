"""ImageNav: reach the place shown in a goal picture (taken at the episode's ``goal_image_pose``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from autonav.envs.base import NavEnv
from autonav.envs.config import ImageNavConfig
from autonav.episodes import Episode
from autonav.sim.agent import AgentState
from autonav.sim.normals import normals_from_depth
from autonav.sim.renderer import Frame
from autonav.sim.simulator import Simulator

IMAGEGOAL_KEY = "imagegoal"
IMAGEGOAL_DEPTH_KEY = "imagegoal_depth"


class ImageNavEnv(NavEnv):
    """Image-goal navigation (``autonav/ImageNav-v0``).

    Default: ``Discrete(4)`` with STOP, success when STOP is called within 1 m (geodesic) of the goal.
    The goal sensor ``imagegoal`` is the RGB picture at the goal pose, rendered once per episode. With
    ``goal_depth=True`` the same render also gives ``imagegoal_depth``, normalised like ``depth``. With
    ``panorama=True`` both the views and the goal are 4-camera 360-degree panoramas laid side by side.
    """

    def __init__(
        self,
        config: ImageNavConfig | None = None,
        split: str = "train",
        episodes: str | Path | Sequence[Episode] | None = None,
        render_mode: str | None = None,
    ) -> None:
        self._goal_image: np.ndarray | None = None
        self._goal_depth: np.ndarray | None = None
        super().__init__(config if config is not None else ImageNavConfig(), split, episodes, render_mode)

    @property
    def panorama(self) -> bool:
        return bool(getattr(self.config, "panorama", False))

    @property
    def with_goal_depth(self) -> bool:
        return bool(getattr(self.config, "goal_depth", False))

    def _view_shape(self) -> tuple[int, int]:
        h, w = self.config.sim.height, self.config.sim.width
        return (h, 4 * w) if self.panorama else (h, w)

    def _goal_space(self) -> dict[str, spaces.Space]:
        h, w = self._view_shape()
        out: dict[str, spaces.Space] = {IMAGEGOAL_KEY: spaces.Box(0, 255, (h, w, 3), np.uint8)}
        if self.with_goal_depth:
            out[IMAGEGOAL_DEPTH_KEY] = spaces.Box(0.0, 1.0, (h, w, 1), np.float32)
        return out

    def _render_views(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.panorama:
            return super()._render_views()
        assert self.sim is not None
        return stitch_panorama(self.sim.render_panorama())

    def _normals(self, depth: np.ndarray) -> np.ndarray:
        if not self.panorama:
            return super()._normals(depth)
        # Each quarter is its own camera; normals are in that camera's frame.
        quarters = np.split(depth, 4, axis=1)
        return np.concatenate([normals_from_depth(q, self.config.sim.hfov) for q in quarters], axis=1)

    def _begin_episode(self, sim: Simulator, episode: Episode) -> None:
        gx, gy = episode.goal_xy
        goal_state = AgentState(gx, gy, episode.goal_image_yaw)
        if self.panorama:
            rgb, depth = stitch_panorama(sim.render_panorama(goal_state))
        else:
            frame = sim.render_at(goal_state)
            rgb, depth = frame.rgb, frame.depth
        self._goal_image = np.ascontiguousarray(rgb, dtype=np.uint8)
        self._goal_depth = normalise_depth(depth, self.config.sim.far) if self.with_goal_depth else None

    def _goal_observation(self) -> dict[str, Any]:
        assert self._goal_image is not None
        out: dict[str, Any] = {IMAGEGOAL_KEY: self._goal_image.copy()}
        if self._goal_depth is not None:
            out[IMAGEGOAL_DEPTH_KEY] = self._goal_depth.copy()
        return out

    @property
    def goal_image(self) -> np.ndarray | None:
        """The current episode's goal picture (uint8)."""
        return self._goal_image

    @property
    def goal_depth(self) -> np.ndarray | None:
        """The current episode's normalised goal depth (float32 HxWx1), or None without ``goal_depth``."""
        return self._goal_depth


PANORAMA_ORDER = (1, 0, 3, 2)
"""Simulator cameras (front, left, back, right) laid out left to right as left | front | right | back, so
adjacent views share an edge and the strip reads as one continuous clockwise sweep."""


def stitch_panorama(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """A 4-camera :class:`~autonav.sim.renderer.Frame` ``(4, H, W, ...)`` as ``(rgb Hx4Wx3, depth Hx4W)``."""
    rgb = np.concatenate([frame.rgb[i] for i in PANORAMA_ORDER], axis=1)
    depth = np.concatenate([frame.depth[i] for i in PANORAMA_ORDER], axis=1)
    return rgb, depth


def normalise_depth(depth: np.ndarray, far: float) -> np.ndarray:
    """Depth in metres (HxW) as the env's ``depth`` sensor gives it: ``clip(depth / far, 0, 1)``, float32 HxWx1."""
    return np.clip(depth / far, 0.0, 1.0).astype(np.float32)[..., None]
