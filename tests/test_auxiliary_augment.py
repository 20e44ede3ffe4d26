"""Augmentation keeps labels true: flips mirror geometry and swap turns; jitter touches RGB only."""

from __future__ import annotations

import numpy as np
import torch

from autonav.auxiliary.batch import PairBatch, augment, color_jitter, hflip, pairs_from_numpy
from autonav.sim.agent import Action

B, H, W = 4, 6, 8


def _batch() -> PairBatch:
    g = torch.Generator().manual_seed(0)
    normals = torch.randn(B, 3, H, W, generator=g)
    return PairBatch(
        rgb=torch.rand(B, 2, 3, H, W, generator=g),
        depth=torch.rand(B, 2, 1, H, W, generator=g),
        depth_valid=torch.rand(B, 1, H, W, generator=g) > 0.3,
        normals=normals / normals.norm(dim=1, keepdim=True),
        normals_valid=torch.rand(B, 1, H, W, generator=g) > 0.3,
        action=torch.tensor([int(Action.MOVE_FORWARD), int(Action.TURN_LEFT), int(Action.TURN_RIGHT),
                             int(Action.TURN_LEFT)]),
        pair_valid=torch.tensor([True, True, True, False]),
    )


def _equal(a: PairBatch, b: PairBatch) -> bool:
    return all(torch.equal(getattr(a, k), getattr(b, k)) for k in
               ("rgb", "depth", "depth_valid", "normals", "normals_valid", "action", "pair_valid"))


def test_flip_twice_is_identity():
    batch = _batch()
    flip = torch.tensor([True, False, True, True])
    assert _equal(hflip(hflip(batch, flip), flip), batch)


def test_flip_mirrors_labels():
    batch = _batch()
    flip = torch.tensor([True, True, True, False])
    out = hflip(batch, flip)
    for i in range(3):
        # both frames of the pair are mirrored together
        assert torch.equal(out.rgb[i], batch.rgb[i].flip(-1))
        assert torch.equal(out.depth[i], batch.depth[i].flip(-1))
        assert torch.equal(out.depth_valid[i], batch.depth_valid[i].flip(-1))
        # x (right) is negated at the mirrored pixel, y and z are kept
        assert torch.equal(out.normals[i, 0], -batch.normals[i, 0].flip(-1))
        assert torch.equal(out.normals[i, 1:], batch.normals[i, 1:].flip(-1))
    # forward stays forward, left <-> right; the unflipped sample is untouched
    assert out.action.tolist() == [int(Action.MOVE_FORWARD), int(Action.TURN_RIGHT), int(Action.TURN_LEFT),
                                   int(Action.TURN_LEFT)]
    assert torch.equal(out.rgb[3], batch.rgb[3]) and torch.equal(out.normals[3], batch.normals[3])
    assert torch.equal(out.pair_valid, batch.pair_valid)


def test_flip_matches_mirrored_geometry():
    """A plane tilted to the right, seen mirrored, is tilted to the left: normals x must change sign."""
    from autonav.sim.normals import normals_from_depth

    u = (np.arange(W, dtype=np.float32) + 0.5 - W / 2) / (W / 2)  # x / z per column (90 deg hfov)
    depth = np.tile(2.0 / (1.0 - 0.5 * u), (H, 1))  # the plane z = 2 + 0.5 x: a wall receding to the right
    n = normals_from_depth(depth, 90.0)
    n_mirror = normals_from_depth(depth[:, ::-1].copy(), 90.0)
    batch = _batch()
    batch.normals[0] = torch.from_numpy(n).permute(2, 0, 1)
    out = hflip(batch, torch.tensor([True, False, False, False]))
    np.testing.assert_allclose(out.normals[0].permute(1, 2, 0).numpy()[:, 1:-1], n_mirror[:, 1:-1], atol=1e-4)
    assert abs(n[0, 0, 0]) > 0.1  # the plane's normal really has an x component


def test_color_jitter_rgb_only_and_pairwise():
    batch = _batch()
    out = color_jitter(batch, 0.4, torch.Generator().manual_seed(1))
    assert not torch.equal(out.rgb, batch.rgb)
    assert out.rgb.min() >= 0 and out.rgb.max() <= 1
    for k in ("depth", "depth_valid", "normals", "normals_valid", "action", "pair_valid"):
        assert torch.equal(getattr(out, k), getattr(batch, k))
    # the same jitter on both frames: identical frames stay identical
    same = _batch()
    same.rgb[:, 1] = same.rgb[:, 0]
    j = color_jitter(same, 0.4, torch.Generator().manual_seed(2))
    assert torch.allclose(j.rgb[:, 0], j.rgb[:, 1])
    assert color_jitter(batch, 0.0, torch.Generator()) is batch


def test_augment_is_seeded():
    a = augment(_batch(), torch.Generator().manual_seed(5), flip=True, jitter=0.2)
    b = augment(_batch(), torch.Generator().manual_seed(5), flip=True, jitter=0.2)
    assert _equal(a, b)


def test_pairs_from_numpy_masks():
    n = 5
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 12.0, size=(n, H, W)).astype(np.float16)
    batch = {
        "rgb": rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8),
        "prev_rgb": rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8),
        "depth": depth, "prev_depth": depth,
        "normals": np.tile(np.array([0, 0, -1], np.float16), (n, H, W, 1)),
        "action": np.array([0, -1, 2, 1, 1], np.int8),
        "episode_start": np.array([False, True, False, False, False]),
        "collided": np.array([False, False, False, True, False]),
        "has_prev": np.array([True, True, True, True, False]),
        "index": np.arange(n),
    }
    pairs = pairs_from_numpy(batch, far=10.0, mask_collisions=True)
    assert pairs.pair_valid.tolist() == [True, False, True, False, False]
    assert pairs.action.tolist() == [0, 0, 2, 0, 0]
    assert pairs.depth.max() <= 1.0 and pairs.depth_valid.sum() == int(((depth > 0) & (depth < 10.0)).sum())
    assert pairs_from_numpy(batch, 10.0, mask_collisions=False).pair_valid.tolist() == [True, False, True, True, False]
    assert pairs.encoder_input().shape == (2 * n, 4, H, W)
    # the second half of the encoder input is the current frame
    assert torch.equal(pairs.encoder_input()[n:, :3], pairs.rgb[:, 1])
