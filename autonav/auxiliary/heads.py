"""The auxiliary decoders D, S, R, E, P of §3.2, one module per task.

Dense decoders follow SplitNet's shallow hourglass decoder: from the encoder's feature map, blocks of
(3x3 conv, BatchNorm, ELU) alternate with 2x nearest upsampling until the input resolution is reached, then
a 3x3 conv gives the output channels. Widths start at ``width`` and halve per upsampling (never below 8):
the decoders exist to shape the encoder, and must stay cheap on a 2-core CPU. With ``bilinear_levels``
the last upsampling blocks are left out and the output is finished by bilinear interpolation, since
the full-resolution 8-channel layers are about half of a Stage 1 step (issue 12). One level saves 27 %
of a step at 1 thread, but at the quick budget of benchmarks/evidence/auxiliary_eval.py the normals error rose
(24.8 deg at both seeds against 21.9 / 24.3), so it is off by default.

The pair heads: E classifies the action from the two frames' feature maps, P predicts the flat feature
f(o_t) from f(o_{t-1}) and the one-hot action.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from autonav.auxiliary.batch import NUM_MOTION_ACTIONS, PairBatch
from autonav.auxiliary.config import TASKS
from autonav.auxiliary.losses import (
    depth_l1,
    egomotion_cross_entropy,
    feature_prediction_cosine,
    normals_cosine,
    reconstruction_l1,
)

DENSE_CHANNELS = {"depth": 1, "normals": 3, "reconstruction": 3}


def _conv_block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ELU(inplace=True))


class DenseDecoder(nn.Module):
    """Feature map (B, C, h, w) -> (B, out_channels, H, W) by conv + 2x upsampling blocks."""

    def __init__(self, in_channels: int, out_channels: int, in_size: Sequence[int], out_size: Sequence[int],
                 width: int = 32, bilinear_levels: int = 0) -> None:
        super().__init__()
        self.out_size = (int(out_size[0]), int(out_size[1]))
        ratio = max(self.out_size[0] / in_size[0], self.out_size[1] / in_size[1])
        num_up = max(0, math.ceil(math.log2(ratio) - 1e-9) - bilinear_levels)
        layers: list[nn.Module] = [_conv_block(in_channels, width)]
        ch = width
        for _ in range(num_up):
            nxt = max(8, ch // 2)
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), _conv_block(ch, nxt)]
            ch = nxt
        layers.append(nn.Conv2d(ch, out_channels, 3, padding=1))
        self.body = nn.Sequential(*layers)

    def forward(self, feature_map: Tensor) -> Tensor:
        out = self.body(feature_map)
        if tuple(out.shape[-2:]) != self.out_size:  # bilinear finish, or sizes not a power-of-two multiple
            out = F.interpolate(out, size=self.out_size, mode="bilinear", align_corners=False)
        return out


class EgomotionHead(nn.Module):
    """E(f(o_t), f(o_{t-1})) -> logits over the 3 motion actions (AN-Eq. 7), from the two feature *maps*.

    A turn or a step shows up as a displacement of image content, which the flat feature only encodes
    indirectly; a small conv stack over the channel-concatenated maps (as SplitNet's motion decoder), with
    their difference as a third input, sees it directly and learns in far fewer steps. The gradient still
    reaches the flat feature's source, the feature map, so the policy's input is shaped all the same.
    """

    def __init__(self, feature_channels: int, feature_size: Sequence[int], hidden: int = 128,
                 num_actions: int = NUM_MOTION_ACTIONS) -> None:
        super().__init__()
        pooled = (min(int(feature_size[0]), 4), min(int(feature_size[1]), 4))
        width = max(8, hidden // 2)
        self.conv = nn.Sequential(
            nn.GroupNorm(3, 3 * feature_channels),  # per input, scale-free: encoders' maps start tiny
            nn.Conv2d(3 * feature_channels, width, 1), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, padding=1), nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(pooled),
        )
        self.fc = nn.Sequential(nn.Linear(width * pooled[0] * pooled[1], hidden), nn.ReLU(inplace=True),
                                nn.Linear(hidden, num_actions))

    def forward(self, map_prev: Tensor, map_t: Tensor) -> Tensor:
        # the change between the maps is given explicitly: it is what the motion is read from
        return self.fc(self.conv(torch.cat([map_prev, map_t, map_t - map_prev], dim=1)).flatten(1))


class FeaturePredictionHead(nn.Module):
    """P(f(o_{t-1}), a_t) -> predicted f(o_t) (AN-Eq. 8)."""

    def __init__(self, feature_dim: int, hidden: int = 128, num_actions: int = NUM_MOTION_ACTIONS) -> None:
        super().__init__()
        self.num_actions = num_actions
        self.mlp = nn.Sequential(nn.Linear(feature_dim + num_actions, hidden), nn.ReLU(inplace=True),
                                 nn.Linear(hidden, feature_dim))

    def forward(self, feature_prev: Tensor, action: Tensor) -> Tensor:
        one_hot = F.one_hot(action, self.num_actions).to(feature_prev.dtype)
        return self.mlp(torch.cat([feature_prev, one_hot], dim=1))


class AuxiliaryHeads(nn.Module):
    """The enabled decoders, and the per-task losses (AN-Eq. 4-8) of one batch of pairs."""

    def __init__(self, tasks: Sequence[str], feature_channels: int, feature_size: Sequence[int],
                 feature_dim: int, image_size: Sequence[int], width: int = 32, hidden: int = 128,
                 center_prediction: bool = True, bilinear_levels: int = 0) -> None:
        super().__init__()
        self.center_prediction = center_prediction
        unknown = [t for t in tasks if t not in TASKS]
        if unknown or not tasks:
            raise ValueError(f"tasks: expected a non-empty subset of {TASKS}, got {list(tasks)}")
        self.tasks = [t for t in TASKS if t in tasks]
        self.decoders = nn.ModuleDict()
        for task in self.tasks:
            if task in DENSE_CHANNELS:
                self.decoders[task] = DenseDecoder(feature_channels, DENSE_CHANNELS[task], feature_size,
                                                   image_size, width, bilinear_levels)
            elif task == "egomotion":
                self.decoders[task] = EgomotionHead(feature_channels, feature_size, hidden)
            else:
                self.decoders[task] = FeaturePredictionHead(feature_dim, hidden)

    def predict_dense(self, feature_map: Tensor) -> dict[str, Tensor]:
        """Dense outputs of the enabled decoders for one batch of feature maps."""
        return {t: self.decoders[t](feature_map) for t in self.tasks if t in DENSE_CHANNELS}

    def losses(self, feature_map: Tensor, feature: Tensor, batch: PairBatch) -> dict[str, Tensor]:
        """Per-task losses; ``feature_map``/``feature`` hold the B previous frames, then the B current ones."""
        b = batch.size
        fmap_prev, fmap_t = feature_map[:b], feature_map[b:]
        f_prev, f_t = feature[:b], feature[b:]
        out: dict[str, Tensor] = {}
        dense = self.predict_dense(fmap_t)
        if "depth" in dense:
            out["depth"] = depth_l1(dense["depth"], batch.depth[:, 1], batch.depth_valid)  # AN-Eq. 4
        if "normals" in dense:
            out["normals"] = normals_cosine(dense["normals"], batch.normals, batch.normals_valid)  # AN-Eq. 5
        if "reconstruction" in dense:
            out["reconstruction"] = reconstruction_l1(dense["reconstruction"], batch.rgb[:, 1])  # AN-Eq. 6
        if "egomotion" in self.decoders:
            logits = self.decoders["egomotion"](fmap_prev, fmap_t)
            out["egomotion"] = egomotion_cross_entropy(logits, batch.action, batch.pair_valid)  # AN-Eq. 7
        if "prediction" in self.decoders:
            pred = self.decoders["prediction"](f_prev, batch.action)
            out["prediction"] = feature_prediction_cosine(pred, f_t, batch.pair_valid, self.center_prediction)  # AN-Eq. 8
        return out
