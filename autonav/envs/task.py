"""The task an agent was trained for, as ``agent.pt`` stores it: everything `autonav eval` needs to rebuild
the environment and its episodes, and nothing of the search / retrain config tree that produced it.

A :class:`TaskSpec` is plain data under the checkpoint's ``config`` key (format version 2 of both agent
kinds; format 1 stored the whole experiment config tree there, and each kind's loader derives the spec from
that tree instead, without building an ``ExperimentConfig``)::

    task              "pointnav" (GRU agents) or "imagenav" (the topological agent)
    sim               the SimConfig fields: image height / width, hfov, camera, agent radius, step and turn
                      sizes, grid resolution (what renders the frames and lays out the episodes)
    sensors           the SensorConfig fields: which observations the env returns (rgb, depth, ...)
    max_steps         the episode's step limit
    success_distance  success radius on the geodesic distance, metres
    use_stop          whether the action space has STOP (success then needs STOP inside the radius)
    reward            the RewardConfig fields (AN-Eq. 1: slack, success_bonus, progress_scale)
    bands             difficulty bands of generated evaluation episodes (the agent's own task bands)
    panorama          ImageNav: 4-camera panoramas (``sim.hfov`` is then 90)
    goal_depth        ImageNav: the goal picture in RGB-D

:meth:`TaskSpec.env_config` turns it into the env's :class:`~autonav.envs.PointNavConfig` /
:class:`~autonav.envs.ImageNavConfig`.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from autonav.config import ConfigValueError, bounded, check_bands, check_bounds, from_dict, to_dict
from autonav.envs.config import ImageNavConfig, NavTaskConfig, PointNavConfig, RewardConfig, SensorConfig
from autonav.episodes import BANDS
from autonav.errors import CheckpointError, ConfigError
from autonav.sim.simulator import SimConfig

TASKS: dict[str, type[NavTaskConfig]] = {"pointnav": PointNavConfig, "imagenav": ImageNavConfig}
"""Task name -> the env config class it builds."""


@dataclass
class TaskSpec:
    """An agent's task: the env settings `autonav eval` rebuilds (fields: module docstring)."""

    task: Literal["pointnav", "imagenav"] = "pointnav"
    sim: SimConfig = field(default_factory=SimConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    max_steps: int = bounded(500, ge=1)
    success_distance: float = bounded(0.2, gt=0.0)
    use_stop: bool = False
    reward: RewardConfig = field(default_factory=RewardConfig)
    bands: list[str] = field(default_factory=lambda: list(BANDS))
    panorama: bool = False
    goal_depth: bool = False

    def __post_init__(self) -> None:
        check_bounds(self)
        check_bands(self.bands, BANDS)
        if self.task == "pointnav" and (self.panorama or self.goal_depth):
            raise ConfigValueError("task", "panorama and goal_depth are ImageNav settings, not pointnav")

    def env_config(self) -> NavTaskConfig:
        """The env's config of this task (PointNavConfig or ImageNavConfig)."""
        common = dict(sim=self.sim, sensors=self.sensors, max_steps=self.max_steps,
                      success_distance=self.success_distance, use_stop=self.use_stop, reward=self.reward,
                      bands=list(self.bands))
        if self.task == "imagenav":
            return ImageNavConfig(**common, panorama=self.panorama, goal_depth=self.goal_depth)
        return PointNavConfig(**common)

    @classmethod
    def from_env_config(cls, config: NavTaskConfig) -> TaskSpec:
        """The spec of an env config (its episode-queue settings, e.g. ``num_scenes``, are not the task's)."""
        task = next((name for name, kind in TASKS.items() if type(config) is kind), None)
        if task is None:
            raise TypeError(f"TaskSpec.from_env_config: expected one of {sorted(TASKS)} configs, got "
                            f"{type(config).__name__}")
        return cls(task=task, sim=copy.deepcopy(config.sim),  # type: ignore[arg-type]
                   sensors=copy.deepcopy(config.sensors), max_steps=config.max_steps,
                   success_distance=config.success_distance, use_stop=config.use_stop,
                   reward=copy.deepcopy(config.reward),
                   bands=list(config.bands), panorama=bool(getattr(config, "panorama", False)),
                   goal_depth=bool(getattr(config, "goal_depth", False)))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what ``agent.pt`` stores)."""
        return to_dict(self)

    @classmethod
    def parse(cls, data: Any, where: str) -> TaskSpec:
        """The spec stored at ``where``; anything malformed is one CheckpointError naming the key."""
        try:
            return from_dict(cls, data)
        except ConfigError as err:
            raise CheckpointError(f"{where}: stored task spec (config) is invalid ({err})") from None


def tree_section(tree: Mapping[str, Any], dotted: str, where: str) -> Mapping[str, Any]:
    """``tree["a"]["b"]`` for ``"a.b"`` of a stored config tree ({} where absent); a non-mapping is refused."""
    node: Any = tree
    for key in dotted.split("."):
        node = node.get(key) if isinstance(node, Mapping) else None
        if node is None:
            return {}
    if not isinstance(node, Mapping):
        raise CheckpointError(f"{where}: stored config: {dotted}: expected a mapping, got {type(node).__name__}")
    return node


def parse_section(cls: type, data: Mapping[str, Any], dotted: str, where: str) -> Any:
    """One dataclass of a format-1 config tree (e.g. its ``sim``), read alone: the rest of the tree is not parsed."""
    try:
        return from_dict(cls, dict(data), dotted)
    except ConfigError as err:
        raise CheckpointError(f"{where}: stored config is invalid ({err})") from None


__all__ = ["TASKS", "TaskSpec", "parse_section", "tree_section"]
