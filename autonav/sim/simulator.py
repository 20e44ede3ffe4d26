"""The simulator facade used by the environments: scene + grid + geodesics + agent + (lazy) renderer.

Construction builds the scene data, the occupancy grid and the geodesic graph (about 0.1-0.5 s); the
PyBullet renderer is created on the first :meth:`Simulator.render`, so geometry-only users (episode
generation, expert benchmarks) never start PyBullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autonav.config import ConfigValueError, bounded, check_bounds
from autonav.errors import EpisodeError
from autonav.sim.agent import Action, AgentState, step_agent
from autonav.sim.geodesic import GeodesicCache
from autonav.sim.occupancy import OccupancyGrid, build_occupancy
from autonav.sim.renderer import MAX_SIZE, Frame, SceneRenderer
from autonav.sim.scene import SceneSpec, generate_scene
from autonav.sim.splits import scene_id


@dataclass
class SimConfig:
    """Sensor and agent settings of the simulator (all lengths in metres, angles in degrees)."""

    width: int = bounded(64, ge=1, le=MAX_SIZE)
    """Image width in pixels (1-256)."""
    height: int = bounded(64, ge=1, le=MAX_SIZE)
    """Image height in pixels (1-256)."""
    hfov: float = bounded(90.0, gt=0.0, lt=180.0)
    """Horizontal field of view in degrees."""
    camera_height: float = bounded(1.25, gt=0.0, lt=2.5)
    """Camera height above the floor."""
    near: float = bounded(0.05, gt=0.0)
    """Near clipping plane."""
    far: float = 10.0
    """Far clipping plane; depth is clipped here."""
    agent_radius: float = bounded(0.1, ge=0.0, le=0.5)
    """Radius of the agent disc; obstacles are inflated by it."""
    forward_step: float = bounded(0.25, gt=0.0, le=1.0)
    """Length of MOVE_FORWARD."""
    turn_degrees: float = bounded(10.0, gt=0.0, le=180.0)
    """Angle of TURN_LEFT / TURN_RIGHT."""
    grid_resolution: float = bounded(0.05, gt=0.0, le=0.05)
    """Occupancy / geodesic cell side (<= 0.05 keeps geodesics accurate)."""
    geodesic_cache_size: int = bounded(16, ge=1)
    """Number of goal distance fields kept (LRU)."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if not self.near < self.far:
            raise ConfigValueError("near", f"expected < far ({self.far}), got {self.near}")


class Simulator:
    """One scene with one agent. Not thread-safe; make one per environment."""

    def __init__(self, scene_seed: int | SceneSpec, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.scene: SceneSpec = scene_seed if isinstance(scene_seed, SceneSpec) else generate_scene(int(scene_seed))
        self.grid: OccupancyGrid = build_occupancy(self.scene, self.config.grid_resolution, self.config.agent_radius)
        self.geodesic = GeodesicCache(self.grid, self.config.geodesic_cache_size)
        self._turn = math.radians(self.config.turn_degrees)
        self._renderer: SceneRenderer | None = None
        seed = self.scene.seed if self.scene.seed is not None else 0
        x, y = self.sample_navigable_point(np.random.default_rng(seed))
        self.state = AgentState(x, y, 0.0)
        self.collided = False

    # -- agent ---------------------------------------------------------------------------------------
    def set_state(self, state: AgentState) -> None:
        """Teleport the agent; it must stand on a free cell."""
        if not self.grid.is_free(state.position):
            raise EpisodeError(
                f"agent position ({state.x:.3f}, {state.y:.3f}): not in free space of scene {self._name()}"
            )
        self.state = state
        self.collided = False

    def step(self, action: int | Action) -> bool:
        """Apply a motion action and return whether it collided (STOP is a no-op here; tasks handle it)."""
        result = step_agent(self.state, int(action), self.grid, self.config.forward_step, self._turn)
        self.state, self.collided = result.state, result.collided
        return result.collided

    def peek(self, state: AgentState, action: int | Action) -> tuple[AgentState, bool]:
        """Outcome of ``action`` from ``state`` without moving the agent (for experts and planners)."""
        result = step_agent(state, int(action), self.grid, self.config.forward_step, self._turn)
        return result.state, result.collided

    # -- geometry ------------------------------------------------------------------------------------
    def geodesic_distance(self, xy: tuple[float, float], goal_xy: tuple[float, float]) -> float:
        """Shortest walkable distance in metres (``inf`` if unreachable); the goal's field is cached."""
        return self.geodesic.distance(xy, goal_xy)

    def distance_field(self, goal_xy: tuple[float, float]) -> np.ndarray:
        """Cached geodesic field of ``goal_xy`` over the grid (see :mod:`autonav.sim.geodesic`)."""
        return self.geodesic.field(goal_xy)

    def sample_navigable_point(self, rng: np.random.Generator) -> tuple[float, float]:
        """Uniform random point of the largest connected free region (so every sample can reach every other)."""
        mask = self.grid.largest_component
        cells = self._component_cells(mask)
        k = int(rng.integers(len(cells)))
        i, j = cells[k]
        res = self.grid.resolution
        u, v = rng.random(2) * 0.98 + 0.01  # stay strictly inside the cell
        x = self.grid.origin[0] + (j + u) * res
        y = self.grid.origin[1] + (i + v) * res
        return (float(x), float(y))

    def _component_cells(self, mask: np.ndarray) -> np.ndarray:
        cells = self.grid._cache.get("largest_cells")
        if cells is None:
            cells = np.argwhere(mask)
            if len(cells) == 0:
                raise ValueError("scene has no free space for the agent")
            self.grid._cache["largest_cells"] = cells
        return cells

    # -- sensors -------------------------------------------------------------------------------------
    @property
    def renderer(self) -> SceneRenderer:
        """The PyBullet renderer, created on first use."""
        if self._renderer is None:
            c = self.config
            self._renderer = SceneRenderer(self.scene, c.width, c.height, c.hfov, c.near, c.far)
        return self._renderer

    def render(self) -> Frame:
        """RGB-D frame from the current agent state."""
        return self.renderer.render(self.state, self.config.camera_height)

    def render_panorama(self, state: AgentState | None = None) -> Frame:
        """Four-camera 360-degree frame (front, left, back, right) from ``state`` or the current state."""
        return self.renderer.render_panorama(state or self.state, self.config.camera_height)

    def render_at(self, state: AgentState) -> Frame:
        """RGB-D frame from an arbitrary pose (e.g. an ImageNav goal view) without moving the agent."""
        return self.renderer.render(state, self.config.camera_height)

    def _name(self) -> str:
        return scene_id(self.scene.seed) if self.scene.seed is not None and 0 <= self.scene.seed < 100000 else "<hand-made>"

    def close(self) -> None:
        """Release the renderer (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
