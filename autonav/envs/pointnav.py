"""PointNav: reach a goal given as a polar vector by a noiseless GPS + compass (the paper's task)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from autonav.envs.base import NavEnv, polar_goal
from autonav.envs.config import PointNavConfig
from autonav.episodes import Episode

POINTGOAL_KEY = "pointgoal_with_gps_compass"
MAX_GOAL_DISTANCE = 100.0
"""Upper bound of the distance entry; procedural scenes are at most 15 m x 15 m (diagonal < 21.3 m)."""


class PointNavEnv(NavEnv):
    """PointGoal navigation (``autonav/PointNav-v0``).

    Default is the paper's setting: ``Discrete(3)`` (no STOP), success as soon as the geodesic distance
    drops below 0.2 m, truncation after 500 steps. ``PointNavConfig(use_stop=True)`` gives Habitat's
    STOP rule instead. The goal sensor ``pointgoal_with_gps_compass`` is ``[distance, angle]``.
    """

    def __init__(
        self,
        config: PointNavConfig | None = None,
        split: str = "train",
        episodes: str | Path | Sequence[Episode] | None = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__(config if config is not None else PointNavConfig(), split, episodes, render_mode)

    def _goal_space(self) -> dict[str, spaces.Space]:
        low = np.array([0.0, -np.pi], dtype=np.float32)
        high = np.array([MAX_GOAL_DISTANCE, np.pi], dtype=np.float32)
        return {POINTGOAL_KEY: spaces.Box(low, high, (2,), np.float32)}

    def _goal_observation(self) -> dict[str, Any]:
        assert self.sim is not None
        state = self.sim.state
        return {POINTGOAL_KEY: polar_goal((state.x, state.y), state.yaw, self._goal_xy())}
