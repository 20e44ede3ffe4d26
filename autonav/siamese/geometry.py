"""Whether two camera poses see the same place, from the simulator's exact geometry (no learning, no guess).

Two views are "the same place" (the seed's label Y = 0) when their positions are within a geodesic radius
and each view sees much of what the other sees. The second part is measured by reprojection: every pixel
of view A is lifted to a 3-D point with A's rendered metric depth and the pinhole model of the renderer
(:func:`autonav.sim.normals.backproject`, OpenCV camera frame), moved into camera B's frame, and counted as
seen by B when it falls inside B's image, in front of B, and no nearer surface of B's own depth render
hides it. ``overlap(A, B)`` is the fraction of A's pixels that B sees; the pair's overlap is the smaller of
the two directions, so a close-up inside a wide view does not count as the same place.

Camera axes of a pose ``(x, y, yaw)`` at height ``h`` (z up, yaw counter-clockwise from +x), as
:meth:`autonav.sim.renderer.SceneRenderer.render` sets up its view matrix: forward ``(cos, sin, 0)``, image
right ``(sin, -cos, 0)``, image down ``(0, 0, -1)``.

No torch, no gymnasium: numpy and the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autonav.sim.agent import AgentState
from autonav.sim.normals import backproject, intrinsics
from autonav.sim.simulator import SimConfig

RELATIVE_DEPTH_TOLERANCE = 0.05
"""Part of the occlusion tolerance that grows with depth: one pixel spans more surface far away."""


@dataclass(frozen=True)
class CameraView:
    """One rendered view's geometry: its pose and metric z-depth (H, W), as the renderer returns them."""

    pose: AgentState
    depth: np.ndarray


def camera_axes(yaw: float) -> np.ndarray:
    """Rows: forward, image right, image down, in world coordinates (module docstring)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def world_points(view: CameraView, sim: SimConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(points (H*W, 3), valid (H*W,))``: every pixel lifted to the world; pixels at the far plane (nothing
    rendered there) are not valid."""
    cam = backproject(np.asarray(view.depth, dtype=np.float64), sim.hfov).reshape(-1, 3)  # x right, y down, z fwd
    forward, right, down = camera_axes(view.pose.yaw)
    eye = np.array([view.pose.x, view.pose.y, sim.camera_height])
    points = eye + cam[:, 2:3] * forward + cam[:, 0:1] * right + cam[:, 1:2] * down
    valid = np.asarray(view.depth, dtype=np.float64).reshape(-1) < sim.far * (1.0 - 1e-4)
    return points, valid


def seen_by(points: np.ndarray, b: CameraView, sim: SimConfig, depth_tolerance: float) -> np.ndarray:
    """bool (K,): which world ``points`` (K, 3) camera ``b`` sees: in front of it, inside its image, and not
    behind the surface its depth render holds at that pixel (by more than the tolerance)."""
    forward, right, down = camera_axes(b.pose.yaw)
    rel = np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.array([b.pose.x, b.pose.y, sim.camera_height])
    z, x, y = rel @ forward, rel @ right, rel @ down
    h, w = np.asarray(b.depth).shape
    fx, fy, cx, cy = intrinsics(w, h, sim.hfov)
    in_front = z > sim.near
    zs = np.where(in_front, z, 1.0)
    u, v = fx * x / zs + cx, fy * y / zs + cy
    inside = in_front & (u >= 0.0) & (u < w) & (v >= 0.0) & (v < h)
    cols = np.clip(np.floor(np.where(inside, u, 0.0)).astype(np.int64), 0, w - 1)
    rows = np.clip(np.floor(np.where(inside, v, 0.0)).astype(np.int64), 0, h - 1)
    surface = np.asarray(b.depth, dtype=np.float64)[rows, cols]
    return inside & (z <= surface + depth_tolerance + RELATIVE_DEPTH_TOLERANCE * z)


def seen_fraction(a: CameraView, b: CameraView, sim: SimConfig, depth_tolerance: float) -> float:
    """Fraction of view ``a``'s valid pixels that camera ``b`` sees (:func:`seen_by`)."""
    points, valid = world_points(a, sim)
    if not valid.any():
        return 0.0
    return float(np.count_nonzero(seen_by(points[valid], b, sim, depth_tolerance))) / float(np.count_nonzero(valid))


def view_overlap(a: CameraView, b: CameraView, sim: SimConfig, depth_tolerance: float = 0.1) -> float:
    """The pair's overlap: the smaller of :func:`seen_fraction` in both directions (module docstring)."""
    return min(seen_fraction(a, b, sim, depth_tolerance), seen_fraction(b, a, sim, depth_tolerance))


def same_place(geodesic: float, overlap: float, radius: float, min_overlap: float) -> bool:
    """The label rule: within ``radius`` geodesic metres and at least ``min_overlap`` seen both ways."""
    return bool(math.isfinite(geodesic) and geodesic <= radius and overlap >= min_overlap)


__all__ = ["CameraView", "RELATIVE_DEPTH_TOLERANCE", "camera_axes", "same_place", "seen_by", "seen_fraction",
           "view_overlap", "world_points"]
