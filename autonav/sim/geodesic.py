"""Geodesic (shortest walkable path) distance from a goal to every free cell of an occupancy grid.

Method: exact Dijkstra (``scipy.sparse.csgraph``, C speed) on a **32-connected** grid graph: each cell links
to the cells at offsets (1,0), (1,1), (2,1), (3,1), (3,2) and their mirror images, an edge being kept only
if every cell its segment crosses is free. Why not an 8-connected Dijkstra: it can only walk at multiples
of 45 degrees and overestimates straight-line distances by up to 8.2 %, which would let an agent walk a path
"shorter than the geodesic". With the 32 directions above the largest angular gap is 18.4 degrees, so the
worst overestimate is 1 / cos(9.2 deg) - 1 = 1.3 %. Why not fast marching: scikit-fmm has no wheel for
our Python and would need a compiler at install time; first-order fast marching also overestimates
diagonals by a few percent near the source. A virtual source node joined to the cells around the exact
goal position (weights = true Euclidean distances) removes the half-cell quantisation of the goal.

Fields are cached per goal in a :class:`GeodesicCache` (LRU), so an episode computes its field once and every
step is an O(1) bilinear :func:`lookup`. Unreachable cells hold ``inf``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from autonav.sim.occupancy import OccupancyGrid

OFFSETS: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 0), (1, 1), (1, -1),
    (1, 2), (2, 1), (1, -2), (2, -1),
    (1, 3), (3, 1), (1, -3), (3, -1),
    (2, 3), (3, 2), (2, -3), (3, -2),
)  # fmt: skip
"""Half of the 32 neighbour offsets (row, col); the graph holds each edge in both directions."""

_SOURCE_RADIUS = 2
"""Cells within this many cells (Chebyshev) of the goal are joined to the virtual source."""
_BLOCKED = 1e6
"""Weight of virtual-source edges to cells not in line of sight of the goal (never a shortest path)."""


@dataclass(frozen=True)
class GoalField:
    """Distance field of one goal plus the shortest-path tree (used by the expert to look ahead)."""

    goal_xy: tuple[float, float]
    """Goal as given."""
    source_xy: tuple[float, float]
    """Goal actually used: ``goal_xy``, or the nearest free cell centre when the goal is not free."""
    field: np.ndarray
    """float64 (rows, cols) metres, ``inf`` where unreachable or blocked."""
    parent: np.ndarray
    """int64 (rows * cols,) flat index of the next cell towards the goal; -1 at cells next to the goal
    (go straight to ``source_xy``) and -9999 where unreachable."""


class _Graph:
    """The 32-connected grid graph of one occupancy grid, with a spare last row for the virtual source."""

    def __init__(self, grid: OccupancyGrid) -> None:
        rows, cols = grid.free.shape
        n = rows * cols
        self.rows, self.cols, self.n = rows, cols, n
        free = grid.free
        idx = np.arange(n, dtype=np.int64).reshape(rows, cols)
        heads, tails, weights = [], [], []
        for di, dj in OFFSETS:
            ra, ca = _ranges(di, dj, rows, cols)

            def view(si: int, sj: int, ra: slice = ra, ca: slice = ca) -> np.ndarray:
                return free[ra.start + si : ra.stop + si, ca.start + sj : ca.stop + sj]

            ok_view = view(0, 0) & view(di, dj)
            for si, sj in _crossed(di, dj):
                ok_view &= view(si, sj)
            ok = np.zeros_like(free)
            ok[ra, ca] = ok_view
            src = idx[ok]
            dst = src + di * cols + dj
            w = math.hypot(di, dj) * grid.resolution
            heads += [src, dst]
            tails += [dst, src]
            weights += [np.full(src.size, w), np.full(src.size, w)]
        k = (2 * _SOURCE_RADIUS + 1) ** 2
        self.window = np.array(
            [(a, b) for a in range(-_SOURCE_RADIUS, _SOURCE_RADIUS + 1) for b in range(-_SOURCE_RADIUS, _SOURCE_RADIUS + 1)]
        )
        src_row = np.full(k, n, dtype=np.int64)
        heads.append(src_row)
        tails.append(np.arange(k, dtype=np.int64))  # placeholder columns, rewritten per goal
        weights.append(np.ones(k))
        g = csr_matrix(
            (np.concatenate(weights), (np.concatenate(heads), np.concatenate(tails))), shape=(n + 1, n + 1)
        )
        g.sort_indices()
        self.matrix = g
        start = g.indptr[n]
        self.source_slice = slice(start, start + k)


def _ranges(di: int, dj: int, rows: int, cols: int) -> tuple[slice, slice]:
    return slice(max(0, -di), rows - max(0, di)), slice(max(0, -dj), cols - max(0, dj))


def _crossed(di: int, dj: int) -> set[tuple[int, int]]:
    """Cells (relative) that the segment from (0, 0) to (di, dj) passes through, excluding its ends.

    Samples every half cell; a sample exactly on a cell border counts both cells (no corner cutting).
    """
    out: set[tuple[int, int]] = set()
    steps = int(math.ceil(2 * math.hypot(di, dj))) * 2
    for k in range(1, steps):
        t = k / steps
        r, c = t * di, t * dj
        for rr in {math.ceil(r - 0.5 - 1e-9), math.floor(r + 0.5 + 1e-9)}:
            for cc in {math.ceil(c - 0.5 - 1e-9), math.floor(c + 0.5 + 1e-9)}:
                if abs(rr - r) <= 0.5 + 1e-9 and abs(cc - c) <= 0.5 + 1e-9:
                    out.add((rr, cc))
    out.discard((0, 0))
    out.discard((di, dj))
    return out


def _graph(grid: OccupancyGrid) -> _Graph:
    g = grid._cache.get("geodesic_graph")
    if g is None:
        g = _Graph(grid)
        grid._cache["geodesic_graph"] = g
    return g


def _snap(grid: OccupancyGrid, xy: tuple[float, float]) -> tuple[float, float]:
    """``xy`` if it is free, else the centre of the nearest cell of the largest free component."""
    if grid.is_free(xy):
        return xy
    target = grid.largest_component
    if not target.any():
        return xy
    i, j = grid.world_to_cell(xy)
    rr, cc = np.nonzero(target)
    k = int(np.argmin((rr - i) ** 2 + (cc - j) ** 2))
    return grid.cell_to_world((int(rr[k]), int(cc[k])))


def solve(grid: OccupancyGrid, goal_xy: tuple[float, float]) -> GoalField:
    """Distance field and shortest-path tree from ``goal_xy`` (uncached; prefer :class:`GeodesicCache`)."""
    goal = (float(goal_xy[0]), float(goal_xy[1]))
    source = _snap(grid, goal)
    g = _graph(grid)
    gi, gj = grid.world_to_cell(source)
    cells = g.window + np.array([gi, gj])
    rows, cols = g.rows, g.cols
    cells[:, 0] = cells[:, 0].clip(0, rows - 1)
    cells[:, 1] = cells[:, 1].clip(0, cols - 1)
    flat = cells[:, 0] * cols + cells[:, 1]
    centres = np.stack(
        [grid.origin[0] + (cells[:, 1] + 0.5) * grid.resolution, grid.origin[1] + (cells[:, 0] + 0.5) * grid.resolution],
        axis=1,
    )
    dist = np.hypot(centres[:, 0] - source[0], centres[:, 1] - source[1])
    visible = np.array([_segment_free(grid, source, (float(c[0]), float(c[1]))) for c in centres])
    weights = np.where(visible, np.maximum(dist, 1e-9), _BLOCKED)
    order = np.argsort(flat, kind="stable")
    flat_sorted, w_sorted = flat[order], weights[order]
    # Duplicates appear only when the window was clipped at the grid edge; keep them distinct and harmless.
    dup = np.concatenate([[False], flat_sorted[1:] == flat_sorted[:-1]])
    w_sorted[dup] = _BLOCKED
    m = g.matrix
    m.indices[g.source_slice] = flat_sorted
    m.data[g.source_slice] = w_sorted
    d, pred = dijkstra(m, directed=True, indices=g.n, return_predecessors=True)
    field = d[: g.n].reshape(rows, cols)
    field = np.where(grid.free & (field < _BLOCKED / 2), field, np.inf)
    parent = pred[: g.n].astype(np.int64)
    parent[parent == g.n] = -1
    parent[~np.isfinite(field.ravel())] = -9999
    return GoalField(goal_xy=goal, source_xy=source, field=field, parent=parent)


def distance_field(grid: OccupancyGrid, goal_xy: tuple[float, float]) -> np.ndarray:
    """Geodesic distance in metres from ``goal_xy`` to every cell centre (``inf`` if unreachable)."""
    return solve(grid, goal_xy).field


def lookup(field: np.ndarray, grid: OccupancyGrid, xy: tuple[float, float] | np.ndarray) -> float:
    """Geodesic distance at a continuous point: bilinear between the four nearest cell centres.

    Neighbours holding ``inf`` (blocked cells) are left out and the weights renormalised, so points next to
    walls get a finite, smooth value; a point with no finite neighbour gets ``inf``. O(1).
    """
    res = grid.resolution
    fx = (float(xy[0]) - grid.origin[0]) / res - 0.5
    fy = (float(xy[1]) - grid.origin[1]) / res - 0.5
    j0, i0 = math.floor(fx), math.floor(fy)
    tx, ty = fx - j0, fy - i0
    rows, cols = field.shape
    total = 0.0
    wsum = 0.0
    for di, wy in ((0, 1.0 - ty), (1, ty)):
        i = i0 + di
        if not 0 <= i < rows:
            continue
        for dj, wx in ((0, 1.0 - tx), (1, tx)):
            j = j0 + dj
            if not 0 <= j < cols:
                continue
            v = field[i, j]
            w = wx * wy
            if w > 0.0 and v != math.inf:
                total += w * v
                wsum += w
    if wsum <= 1e-12:
        i, j = grid.world_to_cell(xy)
        if 0 <= i < rows and 0 <= j < cols:
            return float(field[i, j])
        return math.inf
    return total / wsum


_NEAR_CELLS = 3.0
"""Within this many cells of the goal, an unobstructed straight line is the exact geodesic."""


def goal_distance(goal: GoalField, grid: OccupancyGrid, xy: tuple[float, float] | np.ndarray) -> float:
    """Geodesic distance from ``xy`` to the goal of ``goal``: :func:`lookup`, made exact next to the goal.

    Bilinear interpolation of the cone ``|x - goal|`` overestimates by up to half a cell diagonal at the
    goal itself; for points in line of sight within a few cells the Euclidean distance is used instead.
    """
    sx, sy = goal.source_xy
    e = math.hypot(float(xy[0]) - sx, float(xy[1]) - sy)
    if e <= _NEAR_CELLS * grid.resolution and grid.is_free(xy) and _segment_free(grid, (float(xy[0]), float(xy[1])), goal.source_xy):
        return e
    return lookup(goal.field, grid, xy)


def _segment_free(grid: OccupancyGrid, a: tuple[float, float], b: tuple[float, float]) -> bool:
    n = max(2, int(math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / (grid.resolution * 0.5))) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = np.asarray(a)[None, :] * (1.0 - t) + np.asarray(b)[None, :] * t
    return bool(grid.are_free(pts).all())


class GeodesicCache:
    """LRU cache of :class:`GoalField` per goal for one grid (goals keyed to 0.1 mm)."""

    def __init__(self, grid: OccupancyGrid, maxsize: int = 16) -> None:
        self.grid = grid
        self.maxsize = maxsize
        self._items: OrderedDict[tuple[float, float], GoalField] = OrderedDict()

    def get(self, goal_xy: tuple[float, float]) -> GoalField:
        """The (possibly cached) solution for ``goal_xy``."""
        key = (round(float(goal_xy[0]), 4), round(float(goal_xy[1]), 4))
        item = self._items.get(key)
        if item is not None:
            self._items.move_to_end(key)
            return item
        item = solve(self.grid, key)
        self._items[key] = item
        if len(self._items) > self.maxsize:
            self._items.popitem(last=False)
        return item

    def field(self, goal_xy: tuple[float, float]) -> np.ndarray:
        """Distance field for ``goal_xy`` (cached)."""
        return self.get(goal_xy).field

    def distance(self, xy: tuple[float, float], goal_xy: tuple[float, float]) -> float:
        """Geodesic distance from ``xy`` to ``goal_xy`` in metres (``inf`` if unreachable)."""
        return goal_distance(self.get(goal_xy), self.grid, xy)

    def __len__(self) -> int:
        return len(self._items)
