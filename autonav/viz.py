"""Pictures of episodes (OpenCV only): a top-down map with the trajectory, and a video of the episode.

The map is drawn north-up (+x right, +y up) whatever the grid's index convention: pixel centres are
mapped to world coordinates and back to grid cells through the grid's own ``cell_to_world``, so the
picture cannot silently disagree with the occupancy grid. Colours: free floor light, the agent-radius
inflation margin grey, walls dark, clutter brown; the trajectory goes from blue (start) to cyan, the
start is a green dot, the goal a red dot with its success radius.

All images are RGB ``uint8``; conversion to OpenCV's BGR happens only when writing files.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from autonav.episodes import Episode
    from autonav.sim.occupancy import OccupancyGrid
    from autonav.sim.scene import SceneSpec

FREE = (236, 236, 236)
MARGIN = (190, 190, 196)
WALL = (55, 58, 66)
CLUTTER = (150, 100, 60)
START = (40, 170, 60)
GOAL = (215, 40, 40)
AGENT = (250, 180, 0)


class MapCanvas:
    """The static part of a scene's top-down map, drawn once; :meth:`draw` adds an episode on a copy."""

    def __init__(self, grid: OccupancyGrid, scene: SceneSpec | None = None, size: int = 480) -> None:
        free = np.asarray(grid.free, dtype=bool)
        rows, cols = free.shape
        c00 = np.asarray(grid.cell_to_world((0, 0)), dtype=np.float64)
        d_row = np.asarray(grid.cell_to_world((1, 0)), dtype=np.float64) - c00
        d_col = np.asarray(grid.cell_to_world((0, 1)), dtype=np.float64) - c00
        self._c00 = c00
        self._to_cell = np.linalg.inv(np.stack([d_row, d_col], axis=1))  # world delta -> (row, col) delta
        resolution = float(max(np.abs(d_row).max(), np.abs(d_col).max()))
        corners = np.array([c00 + a * (rows - 1) * d_row + b * (cols - 1) * d_col for a in (0, 1) for b in (0, 1)])
        lo = corners.min(axis=0) - resolution / 2.0
        hi = corners.max(axis=0) + resolution / 2.0
        self.xmin, self.ymax = float(lo[0]), float(hi[1])
        extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
        self.px_per_m = size / extent
        self.width = max(1, int(round((hi[0] - lo[0]) * self.px_per_m)))
        self.height = max(1, int(round((hi[1] - lo[1]) * self.px_per_m)))

        # Resample the grid at every pixel centre (nearest cell), north-up.
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        wx = self.xmin + u / self.px_per_m
        wy = self.ymax - v / self.px_per_m
        rc = self._world_to_cell_float(np.stack([wx, wy], axis=-1))
        r = np.clip(np.rint(rc[..., 0]).astype(int), 0, rows - 1)
        c = np.clip(np.rint(rc[..., 1]).astype(int), 0, cols - 1)
        image = np.empty((self.height, self.width, 3), dtype=np.uint8)
        image[:] = MARGIN
        image[free[r, c]] = FREE
        if scene is not None:
            self._draw_scene(image, scene)
        self.base = image

    # ----------------------------------------------------------------------------------------------------
    def _world_to_cell_float(self, xy: np.ndarray) -> np.ndarray:
        return (np.asarray(xy, dtype=np.float64) - self._c00) @ self._to_cell.T

    def to_px(self, xy: Sequence[float]) -> tuple[int, int]:
        """Pixel ``(u, v)`` of a world point (OpenCV order: column, row)."""
        u = (float(xy[0]) - self.xmin) * self.px_per_m
        v = (self.ymax - float(xy[1])) * self.px_per_m
        return int(round(u)), int(round(v))

    def _draw_scene(self, image: np.ndarray, scene: SceneSpec) -> None:
        """Walls and clutter from the scene description (boxes as rotated rectangles, cylinders as discs)."""
        for kind, colour in (("clutter", CLUTTER), ("walls", WALL)):
            for shape in _scene_shapes(scene, kind):
                if shape[0] == "box":
                    _, (cx, cy), (hx, hy), yaw = shape
                    corners = [
                        (cx + dx * math.cos(yaw) - dy * math.sin(yaw), cy + dx * math.sin(yaw) + dy * math.cos(yaw))
                        for dx, dy in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
                    ]
                    pts = np.array([self.to_px(p) for p in corners], dtype=np.int32)
                    cv2.fillConvexPoly(image, pts, colour, lineType=cv2.LINE_AA)
                else:
                    _, (cx, cy), radius = shape
                    cv2.circle(image, self.to_px((cx, cy)), max(1, int(round(radius * self.px_per_m))), colour, -1, cv2.LINE_AA)

    # ----------------------------------------------------------------------------------------------------
    def draw(
        self,
        trajectory: Sequence[Sequence[float]] = (),
        start: Sequence[float] | None = None,
        goal: Sequence[float] | None = None,
        goal_radius: float | None = None,
    ) -> np.ndarray:
        """The map with a trajectory (``(x, y[, yaw])`` poses), start, goal and the agent's last heading."""
        image = self.base.copy()
        dot = max(3, int(round(0.12 * self.px_per_m)))
        thickness = max(2, int(round(0.04 * self.px_per_m)))
        if goal is not None and goal_radius:
            cv2.circle(image, self.to_px(goal), max(1, int(round(goal_radius * self.px_per_m))), GOAL, 1, cv2.LINE_AA)
        pts = [self.to_px(p) for p in trajectory]
        for i in range(1, len(pts)):
            t = i / max(1, len(pts) - 1)
            colour = (int(30 * (1 - t)), int(90 + 130 * t), int(230 - 20 * t))
            cv2.line(image, pts[i - 1], pts[i], colour, thickness, cv2.LINE_AA)
        if start is not None:
            cv2.circle(image, self.to_px(start), dot, START, -1, cv2.LINE_AA)
        if goal is not None:
            cv2.circle(image, self.to_px(goal), dot, GOAL, -1, cv2.LINE_AA)
        if pts and len(trajectory[-1]) >= 3:
            x, y, yaw = (float(v) for v in trajectory[-1][:3])
            tip = self.to_px((x + 0.35 * math.cos(yaw), y + 0.35 * math.sin(yaw)))
            cv2.arrowedLine(image, pts[-1], tip, AGENT, thickness, cv2.LINE_AA, tipLength=0.4)
        return image


def _scene_shapes(scene: SceneSpec, kind: str) -> list[tuple]:
    """Footprints of the scene's walls or clutter, without the tag (see :func:`scene_footprints`)."""
    return [shape[:-1] for shape in scene_footprints(scene) if shape[-1] == kind]


def scene_footprints(scene: SceneSpec) -> list[tuple]:
    """2-D footprints of a :class:`~autonav.sim.scene.SceneSpec`, tagged ``"walls"`` or ``"clutter"``:
    ``("box", (x, y), (hx, hy), yaw, tag)`` or ``("cylinder", (x, y), radius, tag)``."""
    out: list[tuple] = []
    for box in scene.walls:
        out.append(("box", (box.x, box.y), (box.hx, box.hy), box.yaw, "walls"))
    for box in scene.boxes:
        out.append(("box", (box.x, box.y), (box.hx, box.hy), box.yaw, "clutter"))
    for cyl in scene.cylinders:
        out.append(("cylinder", (cyl.x, cyl.y), cyl.radius, "clutter"))
    return out


# --------------------------------------------------------------------------------------------------------
# Convenience wrappers


def topdown_map(
    grid: OccupancyGrid,
    trajectory: Sequence[Sequence[float]] = (),
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    goal_radius: float | None = None,
    scene: SceneSpec | None = None,
    size: int = 480,
) -> np.ndarray:
    """One top-down map (RGB uint8) of a scene with an episode drawn on it."""
    return MapCanvas(grid, scene, size).draw(trajectory, start, goal, goal_radius)


def episode_map(
    grid: OccupancyGrid,
    episode: Episode,
    trajectory: Sequence[Sequence[float]] = (),
    scene: SceneSpec | None = None,
    goal_radius: float | None = None,
    canvas: MapCanvas | None = None,
) -> np.ndarray:
    """The map of ``episode`` (its start and goal) with the trajectory walked so far."""
    canvas = canvas if canvas is not None else MapCanvas(grid, scene)
    return canvas.draw(trajectory, episode.start_xy, episode.goal_xy, goal_radius)


def side_by_side(view: np.ndarray, map_image: np.ndarray) -> np.ndarray:
    """The agent's RGB view scaled to the map's height, placed left of the map."""
    h = map_image.shape[0]
    scale = h / view.shape[0]
    view = cv2.resize(view, (max(1, int(round(view.shape[1] * scale))), h), interpolation=cv2.INTER_NEAREST)
    return np.concatenate([view, map_image], axis=1)


def episode_frame(
    rgb: np.ndarray,
    grid: OccupancyGrid,
    trajectory: Sequence[Sequence[float]],
    episode: Episode,
    scene: SceneSpec | None = None,
    canvas: MapCanvas | None = None,
) -> np.ndarray:
    """One video frame: the RGB observation beside the map with the trajectory so far."""
    return side_by_side(rgb, episode_map(grid, episode, trajectory, scene, canvas=canvas))


def save_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB image as PNG (creating the folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write PNG")
    return path


def write_video(path: str | Path, frames: Sequence[np.ndarray], fps: float = 10.0, strip_frames: int = 8) -> Path:
    """Write RGB frames as an mp4 (``cv2.VideoWriter``, ``mp4v``); returns the file written.

    If no mp4 codec is available in this OpenCV build, falls back to a PNG strip of ``strip_frames``
    evenly spaced frames next to ``path`` (``<stem>_strip.png``), so a demo never fails for lack of a codec.
    """
    if not frames:
        raise ValueError("write_video: no frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    h2, w2 = h + h % 2, w + w % 2  # most codecs want even sizes
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w2, h2))
    ok = writer.isOpened()
    if ok:
        for frame in frames:
            padded = np.zeros((h2, w2, 3), dtype=np.uint8)
            padded[:h, :w] = frame[:h, :w]
            writer.write(cv2.cvtColor(padded, cv2.COLOR_RGB2BGR))
        writer.release()
        ok = path.is_file() and path.stat().st_size > 0
    if ok:
        return path
    picks = np.linspace(0, len(frames) - 1, num=min(strip_frames, len(frames))).round().astype(int)
    strip = np.concatenate([frames[i] for i in picks], axis=1)
    return save_png(path.with_name(f"{path.stem}_strip.png"), strip)
