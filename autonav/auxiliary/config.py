"""Settings of Stage 1 (auxiliary pretraining), one field per knob (loaded by :func:`autonav.config.from_dict`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from autonav.utils.precision import check_precision

TASKS = ("depth", "normals", "reconstruction", "egomotion", "prediction")
"""The five decoders of §3.2: D, S, R, E, P (Eq. 4-8)."""


def _default_weights() -> dict[str, float]:
    return {task: 1.0 for task in TASKS}


@dataclass
class AuxiliaryConfig:
    """Stage 1: train the encoder (a supernet path per step, or one fixed encoder) on the auxiliary tasks."""

    iterations: int = 2000
    """Optimiser steps in total (a resumed run continues up to this count)."""
    batch_size: int = 32
    """Frame pairs (o_{t-1}, o_t) per step; the encoder sees 2x this many images."""
    lr: float = 5e-4
    """Adam learning rate (encoder weights and heads)."""
    weight_decay: float = 0.0
    """Adam (L2) weight decay; unsampled supernet ops are not decayed (their grads are None)."""
    weights: dict[str, float] = field(default_factory=_default_weights)
    """lambda per task (Eq. 9); a task that is absent or has weight 0 gets no decoder at all."""
    decoder_width: int = 32
    """Channels of the first decoder block; halved at each upsampling, never below 8."""
    decoder_bilinear_levels: int = 0
    """Last 2x upsamplings of D, S, R replaced by a bilinear finish (1: a 27 % faster step, worse normals)."""
    head_hidden: int = 128
    """Hidden width of the egomotion and feature-prediction MLPs."""
    center_prediction: bool = True
    """Eq. 8 on batch-centred features (mean target subtracted), so a constant feature cannot win it."""
    hflip: bool = True
    """Random horizontal flip of each pair (normals' x negated, TURN_LEFT/TURN_RIGHT swapped)."""
    color_jitter: float = 0.0
    """Strength of brightness/contrast/saturation jitter on RGB only (0 disables; 0.2 is mild)."""
    mask_collisions: bool = True
    """Drop pairs whose step collided from the egomotion and prediction losses (the view may not move)."""
    buffer_shards: int = 4
    """Shards held in memory at once by the stream; frames are shuffled within this buffer."""
    seed: int = 0
    """Seeds the data order, path sampling, augmentation and weight initialisation of the heads."""
    checkpoint_every: int = 500
    """Write ``checkpoint.pt`` every this many steps (and at the end)."""
    log_every: int = 10
    """TensorBoard scalars every this many steps."""
    eval_every: int = 0
    """Evaluate on held-out frames (metrics + PNG grid) every this many steps; 0 = only at the end."""
    eval_frames: int = 512
    """Held-out frames used per evaluation (the first ones of the held-out store)."""
    eval_paths: int = 1
    """Supernet paths evaluated per evaluation (sampled with their own seed, not the training RNG)."""
    bn_calibration_batches: int = 8
    """Training batches used to re-estimate BatchNorm statistics of a supernet path before evaluating it."""
    grid_frames: int = 6
    """Rows in the PNG prediction grid."""
    precision: str = "auto"
    """Arithmetic of the forward/backward: ``bf16`` autocast, ``fp32``, or ``auto`` (bf16 where native).

    Losses and GroupNorm stay fp32 either way (:mod:`autonav.utils.precision`)."""
    progress: bool = True
    """Show a tqdm progress bar."""

    def __post_init__(self) -> None:
        for name in ("iterations", "batch_size", "decoder_width", "head_hidden", "buffer_shards",
                     "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("eval_every", "eval_frames", "eval_paths", "bn_calibration_batches", "grid_frames",
                     "decoder_bilinear_levels"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")
        check_precision(self.precision)
        if self.lr <= 0:
            raise ValueError(f"lr: expected > 0, got {self.lr}")
        if self.color_jitter < 0:
            raise ValueError(f"color_jitter: expected >= 0, got {self.color_jitter}")
        unknown = sorted(set(self.weights) - set(TASKS))
        if unknown:
            raise ValueError(f"weights.{unknown[0]}: unknown task (known: {', '.join(TASKS)})")
        negative = [k for k, v in self.weights.items() if v < 0]
        if negative:
            raise ValueError(f"weights.{negative[0]}: expected >= 0, got {self.weights[negative[0]]}")
        if not self.tasks:
            raise ValueError("weights: at least one task needs a positive weight")

    @property
    def tasks(self) -> list[str]:
        """Enabled tasks, in the order of §3.2."""
        return [t for t in TASKS if self.weights.get(t, 0.0) > 0]
