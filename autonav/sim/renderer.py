"""PyBullet renderer of a :class:`~autonav.sim.scene.SceneSpec`: one DIRECT client, CPU tiny renderer.

Why this shape: each renderer owns its own ``BulletClient`` so several environments can live in one
process; the projection matrix is computed once; :meth:`SceneRenderer.render` is one ``getCameraImage``
call (shadows off, no segmentation mask) plus a few vectorised numpy operations, so an environment step
costs little more than the raw rasterisation.

PyBullet's ``fov`` argument is the *vertical* field of view; we take the horizontal one (the usual
convention for navigation agents) and convert: ``vfov = 2 atan(tan(hfov / 2) * H / W)``.

Depth is the metric z-depth (distance along the optical axis) ``far * near / (far - (far - near) * b)`` of
the OpenGL depth buffer value ``b``, clipped to ``far``.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from autonav.sim.agent import AgentState
from autonav.sim.scene import Box, Cylinder, SceneSpec, Texture
from autonav.sim.textures import texture_file

@contextlib.contextmanager
def _quiet_stdout(fds: tuple[int, ...] = (1,)) -> Iterator[None]:
    """Silence C-level writes to the given file descriptors (PyBullet's banner lines) for the block.

    Python exceptions are unaffected: they propagate and are printed after the descriptors are restored.
    """
    saved: list[tuple[int, int]] = []
    try:
        for fd in fds:
            saved.append((fd, os.dup(fd)))
        with open(os.devnull, "w") as null:
            for fd, _ in saved:
                os.dup2(null.fileno(), fd)
        yield
    finally:
        _flush_c_stdout()  # C stdio buffers: flush while still pointed at /dev/null
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


def _flush_c_stdout() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no libc symbol table (non-POSIX): nothing to flush
        pass


with _quiet_stdout((1, 2)):  # its import prints the build date on stderr
    import pybullet as p
    from pybullet_utils.bullet_client import BulletClient

MAX_SIZE = 256
PANORAMA_YAWS = (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)
"""Yaw offsets of the 4 panorama cameras: front, left, back, right (counter-clockwise)."""
CEILING_RGB = (0.92, 0.92, 0.9)
_FLOOR_THICKNESS = 0.02


@dataclass(frozen=True)
class Frame:
    """One observation: RGB uint8 (H, W, 3) and metric z-depth float32 (H, W) clipped to ``far``.

    For a panorama both arrays gain a leading axis of 4 cameras, ordered as :data:`PANORAMA_YAWS`.
    """

    rgb: np.ndarray
    depth: np.ndarray


def vertical_fov(hfov_deg: float, width: int, height: int) -> float:
    """Vertical FOV in degrees of a camera with horizontal FOV ``hfov_deg`` and square pixels."""
    return math.degrees(2.0 * math.atan(math.tan(math.radians(hfov_deg) / 2.0) * height / width))


class SceneRenderer:
    """Renders RGB-D views of one scene from agent poses."""

    def __init__(
        self,
        scene: SceneSpec,
        width: int = 64,
        height: int = 64,
        hfov_deg: float = 90.0,
        near: float = 0.05,
        far: float = 10.0,
    ) -> None:
        if not (1 <= width <= MAX_SIZE and 1 <= height <= MAX_SIZE):
            raise ValueError(f"image size {width}x{height}: expected each side in [1, {MAX_SIZE}]")
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"hfov {hfov_deg}: expected (0, 180) degrees")
        if not 0.0 < near < far:
            raise ValueError(f"near/far {near}/{far}: expected 0 < near < far")
        self.scene = scene
        self.width, self.height = int(width), int(height)
        self.hfov_deg, self.near, self.far = float(hfov_deg), float(near), float(far)
        with _quiet_stdout():  # PyBullet's C code prints "argv[0]=" on every connect
            self._client: BulletClient | None = BulletClient(connection_mode=p.DIRECT)
        self._projection = self._client.computeProjectionMatrixFOV(
            fov=vertical_fov(hfov_deg, width, height), aspect=width / height, nearVal=near, farVal=far
        )
        self._textures: dict[Texture, int] = {}
        self._build()

    # -- scene construction -------------------------------------------------------------------------
    def _texture_id(self, tex: Texture) -> int:
        tid = self._textures.get(tex)
        if tid is None:
            tid = self.client.loadTexture(str(texture_file(tex)))
            self._textures[tex] = tid
        return tid

    def _add_box(self, cx: float, cy: float, cz: float, half: tuple[float, float, float], yaw: float, tex: Texture | None, rgba: tuple[float, ...] = (1, 1, 1, 1)) -> None:
        c = self.client
        vis = c.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba))
        body = c.createMultiBody(
            baseMass=0,
            baseVisualShapeIndex=vis,
            basePosition=[cx, cy, cz],
            baseOrientation=c.getQuaternionFromEuler([0.0, 0.0, yaw]),
        )
        if tex is not None:
            c.changeVisualShape(body, -1, textureUniqueId=self._texture_id(tex))

    def _add_cylinder(self, cyl: Cylinder, tex: Texture) -> None:
        c = self.client
        vis = c.createVisualShape(p.GEOM_CYLINDER, radius=cyl.radius, length=cyl.height, rgbaColor=[1, 1, 1, 1])
        body = c.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, basePosition=[cyl.x, cyl.y, cyl.height / 2])
        c.changeVisualShape(body, -1, textureUniqueId=self._texture_id(tex))

    def _build(self) -> None:
        s = self.scene
        for i, room in enumerate(s.rooms):
            look = s.appearance_of(i)
            half = ((room.x1 - room.x0) / 2, (room.y1 - room.y0) / 2, _FLOOR_THICKNESS / 2)
            self._add_box(*room.center, -_FLOOR_THICKNESS / 2, half, 0.0, look.floor)
        box: Box
        for box in s.walls:
            self._add_box(box.x, box.y, box.height / 2, (box.hx, box.hy, box.height / 2), box.yaw, s.appearance_of(box.room).wall)
        for box in s.boxes:
            self._add_box(box.x, box.y, box.height / 2, (box.hx, box.hy, box.height / 2), box.yaw, s.appearance_of(box.room).clutter)
        for cyl in s.cylinders:
            self._add_cylinder(cyl, s.appearance_of(cyl.room).clutter)
        if s.ceiling:
            x0, y0, x1, y1 = s.bounds
            half = ((x1 - x0) / 2, (y1 - y0) / 2, _FLOOR_THICKNESS / 2)
            self._add_box((x0 + x1) / 2, (y0 + y1) / 2, s.wall_height + _FLOOR_THICKNESS / 2, half, 0.0, None, (*CEILING_RGB, 1.0))

    # -- rendering ----------------------------------------------------------------------------------
    @property
    def client(self) -> BulletClient:
        if self._client is None:
            raise RuntimeError("SceneRenderer is closed")
        return self._client

    def render(self, state: AgentState, camera_height: float = 1.25, yaw_offset: float = 0.0) -> Frame:
        """RGB and metric depth seen from ``state`` with the camera ``camera_height`` m above the floor."""
        yaw = state.yaw + yaw_offset
        eye = (state.x, state.y, camera_height)
        target = (state.x + math.cos(yaw), state.y + math.sin(yaw), camera_height)
        view = self.client.computeViewMatrix(eye, target, (0.0, 0.0, 1.0))
        _, _, rgba, buf, _ = self.client.getCameraImage(
            self.width,
            self.height,
            viewMatrix=view,
            projectionMatrix=self._projection,
            shadow=0,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)
        buf = np.asarray(buf, dtype=np.float32).reshape(self.height, self.width)
        depth = self.far * self.near / (self.far - (self.far - self.near) * buf)
        np.minimum(depth, self.far, out=depth)
        return Frame(rgb=np.ascontiguousarray(rgba[..., :3]), depth=depth)

    def render_panorama(self, state: AgentState, camera_height: float = 1.25) -> Frame:
        """Four views 90 degrees apart (front, left, back, right), stacked on a leading axis."""
        frames = [self.render(state, camera_height, off) for off in PANORAMA_YAWS]
        return Frame(rgb=np.stack([f.rgb for f in frames]), depth=np.stack([f.depth for f in frames]))

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self._client is not None:
            try:
                self._client.disconnect()
            except p.error:
                pass
            self._client = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: the module may already be gone
            pass
