"""A synthetic Stage-1 frame store whose labels are learnable, for tests and speed benchmarks.

The view slides over a smooth random canvas according to the action (forward: down, left / right:
sideways), so the auxiliary heads can learn the action, depth and normals of a few shards in seconds,
without the simulator. ``tests/test_auxiliary_train.py`` trains on it; ``benchmarks/speed/distributed_speed.py``
times Stage 1 on it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from autonav.data.shards import FrameShards, write_index, write_shard

SIZE = 32
FAR = 10.0
MOVES = {0: (2, 0), 1: (0, -2), 2: (0, 2)}  # forward: view slides down; left/right: view slides sideways


def _smooth(rng: np.random.Generator, shape: tuple[int, int], channels: int) -> np.ndarray:
    import cv2

    coarse = rng.random((shape[0] // 8 + 1, shape[1] // 8 + 1, channels)).astype(np.float32)
    return cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC).reshape(*shape, channels)


def synthetic_frames(root: str | Path, shards: int = 3, frames: int = 48, episode: int = 12,
                     seed: int = 0) -> FrameShards:
    """Synthetic frames whose labels are learnable: the view slides over a canvas according to the action."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    entries = []
    for j in range(shards):
        rows = {k: [] for k in ("rgb", "depth", "normals", "action", "episode_start", "collided")}
        for _ in range(frames // episode):
            canvas_rgb = _smooth(rng, (4 * SIZE, 4 * SIZE), 3)
            canvas_depth = 1.0 + 6.0 * _smooth(rng, (4 * SIZE, 4 * SIZE), 1)[..., 0]
            r, c = SIZE, SIZE
            for t in range(episode):
                a = int(rng.integers(3)) if t else -1
                if t:
                    r, c = r + MOVES[a][0], c + MOVES[a][1]
                depth = canvas_depth[r:r + SIZE, c:c + SIZE]
                gy, gx = np.gradient(depth)
                n = np.stack([gx, gy, -np.ones_like(gx)], axis=-1)
                rows["rgb"].append((canvas_rgb[r:r + SIZE, c:c + SIZE] * 255).clip(0, 255).astype(np.uint8))
                rows["depth"].append(depth.astype(np.float16))
                rows["normals"].append((n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float16))
                rows["action"].append(a)
                rows["episode_start"].append(t == 0)
                rows["collided"].append(False)
        arrays = {k: np.asarray(v) for k, v in rows.items()}
        arrays["action"] = arrays["action"].astype(np.int8)
        name = f"shard_{j:05d}.npz"
        write_shard(root / name, arrays)
        d = arrays["depth"].astype(np.float64)
        entries.append({"file": name, "frames": frames, "stats": {"depth_sum": float(d.sum()), "depth_count": float(d.size)}})
    fields = {k: {"dtype": str(v.dtype), "shape": list(v.shape[1:])} for k, v in arrays.items()}
    write_index(root, shards=entries, fields=fields, image_size=(SIZE, SIZE),
                provenance={"sim": {"far": FAR, "hfov": 90.0}}, complete=True)
    return FrameShards(root)


__all__ = ["FAR", "MOVES", "SIZE", "synthetic_frames"]
