"""Typed settings of the navigation tasks (one dataclass per task; fields carry their meaning).

They load from YAML through :func:`autonav.config.from_dict`, so a typo or a wrong type is a
``ConfigError`` naming the dotted key. Ranges (:func:`autonav.config.bounded`) surface the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autonav.config import ConfigValueError, bounded, check_bounds
from autonav.episodes import BANDS
from autonav.sim.simulator import SimConfig


@dataclass
class RewardConfig:
    """AN-Eq. 1: ``r_t = d_{t-1} - d_t + slack`` plus ``success_bonus`` on the step that succeeds."""

    slack: float = -0.01
    """lambda, the per-step time penalty."""
    success_bonus: float = 2.5
    """theta, added once when the episode ends in success."""
    progress_scale: float = bounded(1.0, gt=0.0)
    """Factor on the progress term ``d_{t-1} - d_t`` (the topological seed's lambda, §3.3); 1 in AN-Eq. 1."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class SensorConfig:
    """Which observations the environment returns (keys of the Dict observation)."""

    rgb: bool = True
    """``rgb``: uint8 HxWx3."""
    depth: bool = True
    """``depth``: float32 HxWx1, metres divided by the far plane, in [0, 1]."""
    normals: bool = False
    """``normals``: float32 HxWx3 camera-frame unit vectors computed from the rendered depth (no second render)."""
    prev_action: bool = False
    """``prev_action``: the previous action as ``Discrete(num_actions + 1)``; ``num_actions`` at episode start."""

    def __post_init__(self) -> None:
        if not (self.rgb or self.depth):
            raise ValueError("sensors: enable at least one of rgb, depth")


@dataclass
class NavTaskConfig:
    """Settings shared by PointNav and ImageNav."""

    sim: SimConfig = field(default_factory=SimConfig)
    """Camera and agent settings passed to :class:`autonav.sim.simulator.Simulator`."""
    success_distance: float = bounded(0.2, gt=0.0)
    """Success radius on the geodesic distance to the goal, metres."""
    max_steps: int = bounded(500, ge=1)
    """Episode is truncated after this many actions."""
    use_stop: bool = False
    """True: ``Discrete(4)`` with STOP, success only if STOP is called within the radius. False: ``Discrete(3)``,
    the episode ends in success as soon as the agent is within the radius (the paper's PointNav setting)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    bands: list[str] = field(default_factory=lambda: list(BANDS))
    """Difficulty bands of self-sampled episodes (ignored when an episode list is given)."""
    num_scenes: int = bounded(0, ge=0)
    """Self-sampled episodes come from the first ``num_scenes`` scenes of the split (0: all of them)."""
    episodes_per_scene: int = bounded(10, ge=1)
    """Self-sampling draws this many episodes in a scene before moving to another (keeps scene builds rare)."""
    max_simulators: int = bounded(2, ge=1)
    """Built scenes kept alive per environment (each holds a PyBullet client and its distance fields)."""
    shuffle_episodes: bool = False
    """With an episode list: draw episodes at random (``np_random``) instead of walking the list in order."""

    def __post_init__(self) -> None:
        check_bounds(self)
        unknown = [b for b in self.bands if b not in BANDS]
        if unknown or not self.bands:
            raise ConfigValueError("bands", f"expected a non-empty subset of {list(BANDS)}, got {self.bands}")


@dataclass
class PointNavConfig(NavTaskConfig):
    """PointNav: the goal is given as a polar vector from a noiseless GPS+compass."""


@dataclass
class ImageNavConfig(NavTaskConfig):
    """ImageNav: the goal is the picture taken at the goal pose; STOP within 1 m is success."""

    success_distance: float = bounded(1.0, gt=0.0)
    use_stop: bool = True
    panorama: bool = False
    """Observe and show the goal as a 4-camera 360-degree panorama (the 4 views side by side); needs
    ``sim.hfov = 90`` so the four views tile the circle without gaps or overlap."""
    goal_depth: bool = False
    """Also observe the goal's depth as ``imagegoal_depth`` (float32 HxWx1, normalised like ``depth``), for
    agents that encode the goal with the same RGB-D encoder as the current view."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.panorama and abs(self.sim.hfov - 90.0) > 1e-6:
            raise ConfigValueError("panorama", "needs sim.hfov = 90 so 4 cameras cover 360 degrees, "
                                   f"got {self.sim.hfov}")
