"""Procedural textures (stripes, checker, grid, noise) rendered with numpy and cached as PNG files.

PyBullet only loads textures from files, so each :class:`~autonav.sim.scene.Texture` is drawn once into a
PNG named by the hash of its parameters in a per-user cache folder (``$AUTONAV_CACHE`` or the system temp
dir). Files are written to a temporary name and then renamed, so concurrent workers never read half a file.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from autonav.sim.scene import Texture

TEXTURE_SIZE = 64
"""Texture side in pixels; the tiny renderer samples it nearest-neighbour, so more buys nothing at 64x64."""


def texture_image(tex: Texture, size: int = TEXTURE_SIZE) -> np.ndarray:
    """RGB uint8 image (size x size x 3) of ``tex``; deterministic in its parameters."""
    c1 = np.asarray(tex.color, dtype=np.float32)
    c2 = np.asarray(tex.color2, dtype=np.float32)
    u = (np.arange(size, dtype=np.float32) + 0.5) / size
    uu, vv = np.meshgrid(u, u)
    k = max(1, int(tex.scale))
    if tex.pattern == "plain":
        mix = np.zeros_like(uu)
    elif tex.pattern == "stripes":
        mix = (np.floor(vv * k * 2) % 2).astype(np.float32)
    elif tex.pattern == "checker":
        mix = ((np.floor(uu * k) + np.floor(vv * k)) % 2).astype(np.float32)
    elif tex.pattern == "grid":
        fu, fv = (uu * k) % 1.0, (vv * k) % 1.0
        mix = ((fu < 0.12) | (fv < 0.12)).astype(np.float32)
    elif tex.pattern == "noise":
        rng = np.random.default_rng(tex.seed)
        coarse = rng.random((k + 1, k + 1)).astype(np.float32)
        mix = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC).clip(0.0, 1.0)
    else:
        raise ValueError(f"texture pattern {tex.pattern!r}: unknown")
    img = c1[None, None, :] * (1.0 - mix[..., None]) + c2[None, None, :] * mix[..., None]
    return (img.clip(0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def cache_dir() -> Path:
    """Folder holding the PNG files (created on first use)."""
    root = os.environ.get("AUTONAV_CACHE") or os.path.join(tempfile.gettempdir(), f"autonav-{os.getuid()}")
    path = Path(root) / "textures"
    path.mkdir(parents=True, exist_ok=True)
    return path


def texture_file(tex: Texture, size: int = TEXTURE_SIZE) -> Path:
    """Path of the PNG for ``tex``, drawing it if it is not cached yet."""
    key = hashlib.sha1(repr((tex, size)).encode()).hexdigest()[:20]
    path = cache_dir() / f"{key}.png"
    if not path.is_file():
        img = texture_image(tex, size)
        fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
        os.close(fd)
        try:
            if not cv2.imwrite(tmp, cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise OSError(f"{tmp}: could not write texture")
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
    return path
