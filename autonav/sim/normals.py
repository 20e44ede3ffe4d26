"""Surface normals from a metric depth image, without a second render.

Each pixel is back-projected with the pinhole model; the normal is the cross product of the two image-axis
tangents. Per axis, the one-sided difference (left or right, up or down) with the smaller depth jump is
used, so normals stay correct up to a depth edge instead of smearing across it.

Camera frame (OpenCV convention): +x right, +y down, +z forward along the optical axis. Normals are unit
vectors turned towards the camera (n . p < 0), so a floor seen from above has n ~ (0, -1, 0) and a wall
faced head-on has n ~ (0, 0, -1).
"""

from __future__ import annotations

import math

import numpy as np


def intrinsics(width: int, height: int, hfov_deg: float) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of a pinhole camera with square pixels and horizontal FOV ``hfov_deg``."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return fx, fx, width / 2.0, height / 2.0


def backproject(depth: np.ndarray, hfov_deg: float) -> np.ndarray:
    """Camera-frame points (H, W, 3) of a z-depth image (H, W) in metres."""
    h, w = depth.shape
    fx, fy, cx, cy = intrinsics(w, h, hfov_deg)
    u = (np.arange(w, dtype=np.float32) + 0.5 - cx) / fx
    v = (np.arange(h, dtype=np.float32) + 0.5 - cy) / fy
    z = depth.astype(np.float32)
    return np.stack([z * u[None, :], z * v[:, None], z], axis=-1)


def normals_from_depth(depth: np.ndarray, hfov_deg: float) -> np.ndarray:
    """Unit surface normals (H, W, 3) float32 in the camera frame from z-depth (H, W) in metres."""
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise ValueError(f"depth: expected an (H, W) image with H, W >= 2, got shape {depth.shape}")
    p = backproject(depth, hfov_deg)
    tu = _tangent(p, axis=1)
    tv = _tangent(p, axis=0)
    n = np.cross(tu, tv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(norm, 1e-12)
    flip = np.sum(n * p, axis=-1, keepdims=True) > 0.0
    n = np.where(flip, -n, n)
    degenerate = norm[..., 0] < 1e-12
    if degenerate.any():
        n[degenerate] = (0.0, 0.0, -1.0)
    return n.astype(np.float32)


def _tangent(p: np.ndarray, axis: int) -> np.ndarray:
    """Per-pixel tangent along ``axis``: the one-sided difference with the smaller depth change."""
    fwd = np.diff(p, axis=axis, append=np.take(p, [-1], axis=axis))
    bwd = np.diff(p, axis=axis, prepend=np.take(p, [0], axis=axis))
    # At the borders one side is zero; treat it as unusable.
    last = [slice(None)] * 3
    last[axis] = slice(-1, None)
    first = [slice(None)] * 3
    first[axis] = slice(0, 1)
    dz_f = np.abs(fwd[..., 2])
    dz_b = np.abs(bwd[..., 2])
    dz_f[tuple(last[:2])] = np.inf
    dz_b[tuple(first[:2])] = np.inf
    use_fwd = (dz_f <= dz_b)[..., None]
    return np.where(use_fwd, fwd, bwd)
