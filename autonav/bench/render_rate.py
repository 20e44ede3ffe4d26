"""The renderer's ceiling: bare PyBullet ``getCameraImage`` frames per second at an agent's views.

The speed benchmarks (``benchmarks/speed/rollout_speed.py``, ``eval_speed.py``) divide their env steps/s by
this rate to say what share of the renderer's limit a rollout or an evaluation reaches.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pybullet as p

from autonav.sim.renderer import vertical_fov
from autonav.sim.simulator import Simulator

RAW_FRAMES = 200
"""Frames per raw ``getCameraImage`` measurement (~0.3 s at 64x64)."""


def raw_views(sim: Simulator, count: int, seed: int) -> list[Any]:
    """View matrices at random navigable poses of one scene (the views an agent there would render)."""
    rng = np.random.default_rng(seed)
    client, h = sim.renderer.client, sim.config.camera_height
    views = []
    for _ in range(count):
        x, y = sim.sample_navigable_point(rng)
        yaw = float(rng.uniform(-np.pi, np.pi))
        views.append(client.computeViewMatrix((x, y, h), (x + np.cos(yaw), y + np.sin(yaw), h), (0, 0, 1)))
    return views


def raw_rate(sim: Simulator, views: list[Any]) -> tuple[float, float]:
    """Bare ``getCameraImage`` frames per wall second and per CPU second (no numpy post-processing),
    PyBullet's tiny renderer on this thread."""
    cfg = sim.config
    client = sim.renderer.client
    proj = client.computeProjectionMatrixFOV(fov=vertical_fov(cfg.hfov, cfg.width, cfg.height),
                                             aspect=cfg.width / cfg.height, nearVal=cfg.near, farVal=cfg.far)
    t0, c0 = time.perf_counter(), time.process_time()
    for view in views:
        client.getCameraImage(cfg.width, cfg.height, viewMatrix=view, projectionMatrix=proj, shadow=0,
                              renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK)
    return len(views) / (time.perf_counter() - t0), len(views) / (time.process_time() - c0)


__all__ = ["RAW_FRAMES", "raw_rate", "raw_views"]
