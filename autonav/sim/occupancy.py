"""Top-down occupancy grid of a scene, obstacles inflated by the agent radius.

The agent is a disc, so "can the agent centre be here" is the same question as "is this cell free" on a
grid whose obstacles are grown by the radius. Collision checking (:mod:`autonav.sim.agent`) and geodesic
distances (:mod:`autonav.sim.geodesic`) both read this one grid, so the expert never plans through a gap the
agent cannot pass and the agent never walks where the geodesic says it is blocked.

Layout: ``free[row, col]``, rows along +y, columns along +x; cell (i, j) covers
``origin + (j, i) * resolution`` to ``origin + (j + 1, i + 1) * resolution`` and is free when its centre is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from autonav.sim.scene import Box, Cylinder, SceneSpec

_MARGIN_CELLS = 2


@dataclass(eq=False)
class OccupancyGrid:
    """Boolean free-space grid plus the affine map between world metres and cells."""

    free: np.ndarray
    """bool (rows, cols): True where the agent centre may be."""
    resolution: float
    """Cell side in metres."""
    origin: tuple[float, float]
    """World (x, y) of the lower-left corner of cell (0, 0)."""
    _largest: np.ndarray | None = field(default=None, repr=False)
    _cache: dict = field(default_factory=dict, repr=False)
    """Scratch space for per-grid derived data (the geodesic graph)."""

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape  # type: ignore[return-value]

    def world_to_cell(self, xy: tuple[float, float] | np.ndarray) -> tuple[int, int]:
        """(row, col) of the cell containing world point ``xy`` (may lie outside the grid)."""
        return (
            int(math.floor((xy[1] - self.origin[1]) / self.resolution)),
            int(math.floor((xy[0] - self.origin[0]) / self.resolution)),
        )

    def cell_to_world(self, ij: tuple[int, int] | np.ndarray) -> tuple[float, float]:
        """World (x, y) of the centre of cell ``ij`` = (row, col)."""
        return (
            self.origin[0] + (ij[1] + 0.5) * self.resolution,
            self.origin[1] + (ij[0] + 0.5) * self.resolution,
        )

    def cells_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`world_to_cell` for an (N, 2) array; returns (rows, cols) int arrays."""
        xy = np.asarray(xy, dtype=np.float64)
        rows = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        cols = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        return rows, cols

    def is_free(self, xy: tuple[float, float] | np.ndarray) -> bool:
        """True if the agent centre may stand at ``xy``; everything off the grid is blocked."""
        i, j = self.world_to_cell(xy)
        rows, cols = self.free.shape
        return 0 <= i < rows and 0 <= j < cols and bool(self.free[i, j])

    def are_free(self, xy: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`is_free` for an (..., 2) array of points."""
        rows, cols = self.cells_of(xy)
        inside = (rows >= 0) & (rows < self.free.shape[0]) & (cols >= 0) & (cols < self.free.shape[1])
        out = np.zeros(rows.shape, dtype=bool)
        out[inside] = self.free[rows[inside], cols[inside]]
        return out

    @property
    def largest_component(self) -> np.ndarray:
        """bool mask of the largest 4-connected free region (where episodes may start and end)."""
        if self._largest is None:
            labels, n = ndimage.label(self.free)
            if n == 0:
                self._largest = np.zeros_like(self.free)
            else:
                sizes = np.bincount(labels.ravel())[1:]
                self._largest = labels == (int(np.argmax(sizes)) + 1)
        return self._largest

    def num_components(self) -> int:
        """Number of 4-connected free regions (1 for a well-formed scene)."""
        return int(ndimage.label(self.free)[1])


def build_occupancy(scene: SceneSpec, resolution: float = 0.05, agent_radius: float = 0.1) -> OccupancyGrid:
    """Rasterise ``scene`` at ``resolution`` metres per cell with obstacles grown by ``agent_radius``."""
    if not 0.0 < resolution <= 0.25:
        raise ValueError(f"grid resolution {resolution}: expected (0, 0.25] metres")
    x0, y0, x1, y1 = scene.bounds
    ox, oy = x0 - _MARGIN_CELLS * resolution, y0 - _MARGIN_CELLS * resolution
    cols = int(math.ceil((x1 - ox) / resolution)) + _MARGIN_CELLS
    rows = int(math.ceil((y1 - oy) / resolution)) + _MARGIN_CELLS
    xs = ox + (np.arange(cols) + 0.5) * resolution
    ys = oy + (np.arange(rows) + 0.5) * resolution
    inside_x = (xs > x0) & (xs < x1)
    inside_y = (ys > y0) & (ys < y1)
    free = inside_y[:, None] & inside_x[None, :]
    # Only points inside some room count as floor (hand-made scenes may be L-shaped).
    floor = np.zeros_like(free)
    for r in scene.rooms:
        floor |= ((ys >= r.y0) & (ys <= r.y1))[:, None] & ((xs >= r.x0) & (xs <= r.x1))[None, :]
    free &= floor
    grid = OccupancyGrid(free=free, resolution=resolution, origin=(ox, oy))
    for box in (*scene.walls, *scene.boxes):
        _carve_box(grid, xs, ys, box, agent_radius)
    for cyl in scene.cylinders:
        _carve_cylinder(grid, xs, ys, cyl, agent_radius)
    return grid


def _window(grid: OccupancyGrid, cx: float, cy: float, reach: float) -> tuple[slice, slice]:
    r0, c0 = grid.world_to_cell((cx - reach, cy - reach))
    r1, c1 = grid.world_to_cell((cx + reach, cy + reach))
    rows, cols = grid.free.shape
    return slice(max(r0, 0), min(r1 + 2, rows)), slice(max(c0, 0), min(c1 + 2, cols))


def _carve_box(grid: OccupancyGrid, xs: np.ndarray, ys: np.ndarray, box: Box, radius: float) -> None:
    reach = math.hypot(box.hx, box.hy) + radius
    rs, cs = _window(grid, box.x, box.y, reach)
    dx = xs[cs][None, :] - box.x
    dy = ys[rs][:, None] - box.y
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    lx = np.abs(c * dx + s * dy) - box.hx  # coordinates in the box frame, minus half extents
    ly = np.abs(-s * dx + c * dy) - box.hy
    dist = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
    grid.free[rs, cs] &= dist >= radius


def _carve_cylinder(grid: OccupancyGrid, xs: np.ndarray, ys: np.ndarray, cyl: Cylinder, radius: float) -> None:
    reach = cyl.radius + radius
    rs, cs = _window(grid, cyl.x, cyl.y, reach)
    dist = np.hypot(xs[cs][None, :] - cyl.x, ys[rs][:, None] - cyl.y)
    grid.free[rs, cs] &= dist >= reach
