"""Training pairs as tensors, and label-preserving augmentation of them.

A :class:`PairBatch` holds ``B`` pairs (o_{t-1}, o_t): the encoder sees both frames, the dense heads
(AN-Eq. 4-6) are supervised on o_t, the pair heads (AN-Eq. 7-8) on the step between them.

Augmentation must keep every label true for the augmented image:

* a horizontal flip mirrors the world, so a left turn becomes a right turn (the egomotion label and the
  action fed to the feature predictor are swapped), the camera-frame normals' x component (pointing
  right) changes sign, and both frames of a pair are flipped together or not at all;
* colour jitter changes the RGB input only -- depth and normals are geometry -- with the same jitter on
  both frames (the egomotion head should see motion, not a colour change); the reconstruction target is
  the jittered input, since R reconstructs what the encoder was given.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from autonav.sim.agent import Action

NUM_MOTION_ACTIONS = 3
"""MOVE_FORWARD, TURN_LEFT, TURN_RIGHT: the actions that can lie between two frames."""

_MIRROR = [int(Action.MOVE_FORWARD), int(Action.TURN_RIGHT), int(Action.TURN_LEFT)]
"""Action index -> its mirror image under a horizontal flip."""


@dataclass
class PairBatch:
    """``B`` frame pairs; index 0 on the frame axis is o_{t-1}, index 1 is o_t."""

    rgb: Tensor
    """(B, 2, 3, H, W) float in [0, 1]."""
    depth: Tensor
    """(B, 2, 1, H, W) float, depth / far clipped to [0, 1] (the encoder's depth input and D's target)."""
    depth_valid: Tensor
    """(B, 1, H, W) bool: pixels of o_t with a depth reading (V in AN-Eq. 4)."""
    normals: Tensor
    """(B, 3, H, W) float, unit camera-frame normals of o_t (x right)."""
    normals_valid: Tensor
    """(B, 1, H, W) bool: pixels of o_t with a depth reading and a unit normal (V in AN-Eq. 5)."""
    action: Tensor
    """(B,) long in [0, 3): the action taken between o_{t-1} and o_t (0 where the pair is invalid)."""
    pair_valid: Tensor
    """(B,) bool: both frames are in the same episode (and, with collision masking, the step moved)."""

    @property
    def size(self) -> int:
        return int(self.rgb.shape[0])

    def encoder_input(self) -> Tensor:
        """(2B, 4, H, W) RGB-D: the B previous frames, then the B current ones."""
        x = torch.cat([self.rgb, self.depth], dim=2)  # (B, 2, 4, H, W)
        return torch.cat([x[:, 0], x[:, 1]], dim=0)


def pairs_from_numpy(batch: Mapping[str, np.ndarray], far: float, mask_collisions: bool = True) -> PairBatch:
    """Turn a stream batch (fields plus ``prev_*`` and ``has_prev``) into a :class:`PairBatch`.

    Pairs are invalid when the frame starts an episode (its predecessor belongs to another one), when it is
    the first frame of its shard, when the action is not a motion action, and -- with ``mask_collisions``
    -- when the step collided, since a blocked forward step may leave the view unchanged.
    """
    rgb = np.stack([batch["prev_rgb"], batch["rgb"]], axis=1)  # (B, 2, H, W, 3)
    rgb_t = torch.from_numpy(rgb).permute(0, 1, 4, 2, 3).float().div_(255.0)
    depth_m = np.stack([batch["prev_depth"], batch["depth"]], axis=1).astype(np.float32)  # (B, 2, H, W)
    depth_m_t = torch.from_numpy(depth_m)
    valid = torch.isfinite(depth_m_t[:, 1]) & (depth_m_t[:, 1] > 0) & (depth_m_t[:, 1] < far)
    depth_t = torch.nan_to_num(depth_m_t, nan=0.0, posinf=far).div_(far).clamp_(0.0, 1.0).unsqueeze(2)
    normals = torch.from_numpy(batch["normals"].astype(np.float32)).permute(0, 3, 1, 2).contiguous()
    normals_ok = normals.square().sum(dim=1) > 0.25
    action = torch.from_numpy(batch["action"].astype(np.int64))
    pair_valid = (torch.from_numpy(batch["has_prev"].astype(bool))
                  & ~torch.from_numpy(batch["episode_start"].astype(bool))
                  & (action >= 0) & (action < NUM_MOTION_ACTIONS))
    if mask_collisions and "collided" in batch:
        pair_valid &= ~torch.from_numpy(batch["collided"].astype(bool))
    action = torch.where(pair_valid, action, torch.zeros_like(action))
    return PairBatch(rgb=rgb_t, depth=depth_t, depth_valid=valid.unsqueeze(1), normals=normals,
                     normals_valid=(valid & normals_ok).unsqueeze(1), action=action, pair_valid=pair_valid)


def hflip(batch: PairBatch, flip: Tensor) -> PairBatch:
    """Mirror the pairs where ``flip`` (B,) is True, keeping every label consistent (module docstring)."""
    if not bool(flip.any()):
        return batch
    f5 = flip.view(-1, 1, 1, 1, 1)
    f4 = flip.view(-1, 1, 1, 1)
    normals = batch.normals.flip(-1)
    normals = torch.cat([-normals[:, :1], normals[:, 1:]], dim=1)  # x points right: mirror negates it
    mirror = torch.tensor(_MIRROR, dtype=batch.action.dtype)
    return replace(
        batch,
        rgb=torch.where(f5, batch.rgb.flip(-1), batch.rgb),
        depth=torch.where(f5, batch.depth.flip(-1), batch.depth),
        depth_valid=torch.where(f4, batch.depth_valid.flip(-1), batch.depth_valid),
        normals=torch.where(f4, normals, batch.normals),
        normals_valid=torch.where(f4, batch.normals_valid.flip(-1), batch.normals_valid),
        action=torch.where(flip, mirror[batch.action], batch.action),
    )


def color_jitter(batch: PairBatch, strength: float, generator: torch.Generator) -> PairBatch:
    """Random brightness, contrast and saturation (factors in [1-s, 1+s]) on RGB only, same for both frames."""
    if strength <= 0:
        return batch
    b = batch.size

    def factors() -> Tensor:
        u = torch.rand(b, generator=generator)
        return (1.0 + strength * (2.0 * u - 1.0)).view(b, 1, 1, 1, 1)

    brightness, contrast, saturation = factors(), factors(), factors()
    rgb = batch.rgb * brightness
    mean = rgb.mean(dim=(1, 2, 3, 4), keepdim=True)  # per pair, over both frames
    rgb = (rgb - mean) * contrast + mean
    gray = (0.299 * rgb[:, :, 0:1] + 0.587 * rgb[:, :, 1:2] + 0.114 * rgb[:, :, 2:3])
    rgb = (rgb - gray) * saturation + gray
    return replace(batch, rgb=rgb.clamp(0.0, 1.0))


def augment(batch: PairBatch, generator: torch.Generator, *, flip: bool, jitter: float) -> PairBatch:
    """Train-time augmentation: per-pair horizontal flip with p = 0.5, then colour jitter."""
    if flip:
        batch = hflip(batch, torch.rand(batch.size, generator=generator) < 0.5)
    return color_jitter(batch, jitter, generator)
