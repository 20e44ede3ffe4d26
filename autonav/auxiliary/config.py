"""Settings of Stage 1: auxiliary pretraining (``auxiliary:``) and its frames (``frames:``), one field per knob
(loaded by :func:`autonav.config.from_dict`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from autonav.config import ConfigValueError, bounded, check_bounds, seed_field
from autonav.utils.precision import check_precision

TASKS = ("depth", "normals", "reconstruction", "egomotion", "prediction")
"""The five decoders of §3.2: D, S, R, E, P (AN-Eq. 4-8)."""


def _default_weights() -> dict[str, float]:
    return {task: 1.0 for task in TASKS}


@dataclass
class AuxiliaryConfig:
    """Stage 1: train the encoder (a supernet path per step, or one fixed encoder) on the auxiliary tasks."""

    iterations: int = bounded(2000, ge=1)
    """Optimiser steps in total (a resumed run continues up to this count)."""
    batch_size: int = bounded(32, ge=1)
    """Frame pairs (o_{t-1}, o_t) per step; the encoder sees 2x this many images."""
    lr: float = bounded(5e-4, gt=0.0)
    """Adam learning rate (encoder weights and heads)."""
    weight_decay: float = 0.0
    """Adam (L2) weight decay; unsampled supernet ops are not decayed (their grads are None)."""
    weights: dict[str, float] = field(default_factory=_default_weights)
    """lambda per task (AN-Eq. 9); a task that is absent or has weight 0 gets no decoder at all."""
    decoder_width: int = bounded(32, ge=1)
    """Channels of the first decoder block; halved at each upsampling, never below 8."""
    decoder_bilinear_levels: int = bounded(0, ge=0)
    """Last 2x upsamplings of D, S, R replaced by a bilinear finish (1: a 27 % faster step, worse normals)."""
    head_hidden: int = bounded(128, ge=1)
    """Hidden width of the egomotion and feature-prediction MLPs."""
    center_prediction: bool = True
    """AN-Eq. 8 on batch-centred features (mean target subtracted), so a constant feature cannot win it."""
    hflip: bool = True
    """Random horizontal flip of each pair (normals' x negated, TURN_LEFT/TURN_RIGHT swapped)."""
    color_jitter: float = bounded(0.0, ge=0.0)
    """Strength of brightness/contrast/saturation jitter on RGB only (0 disables; 0.2 is mild)."""
    mask_collisions: bool = True
    """Drop pairs whose step collided from the egomotion and prediction losses (the view may not move)."""
    global_batch_norm: bool = True
    """Under torchrun, BatchNorm normalises over the global batch, so W ranks train what one process does
    (:func:`autonav.utils.distributed.global_batch_norm`). False: per-rank statistics, as plain DDP has them,
    with a few collectives per step instead of two more per BatchNorm layer. On this 2-core machine's gloo, 2 ranks
    ran Stage 1 at 0.32-0.45x one process with it and at 0.85-1.04x without it (benchmarks/speed/distributed_speed.py);
    on NCCL a collective costs far less. Ignored in one process."""
    buffer_shards: int = bounded(4, ge=1)
    """Shards held in memory at once by the stream; frames are shuffled within this buffer."""
    seed: int = seed_field()
    """Seeds the data order, path sampling, augmentation and weight initialisation of the heads."""
    checkpoint_every: int = bounded(500, ge=1)
    """Write ``checkpoint.pt`` every this many steps (and at the end)."""
    log_every: int = bounded(10, ge=1)
    """TensorBoard scalars every this many steps."""
    eval_every: int = bounded(0, ge=0)
    """Evaluate on held-out frames (metrics + PNG grid) every this many steps; 0 = only at the end."""
    eval_frames: int = bounded(512, ge=0)
    """Held-out frames used per evaluation (the first ones of the held-out store)."""
    eval_paths: int = bounded(1, ge=0)
    """Supernet paths evaluated per evaluation (sampled with their own seed, not the training RNG)."""
    bn_calibration_batches: int = bounded(8, ge=0)
    """Training batches used to re-estimate BatchNorm statistics of a supernet path before evaluating it."""
    grid_frames: int = bounded(6, ge=0)
    """Rows in the PNG prediction grid."""
    sampling: Literal["uniform", "fair"] = "uniform"
    """How a supernet's path is drawn each step. ``uniform``: one path, a_i ~ U (SPOS, AN-Eq. 10). ``fair``:
    FairNAS's strict fairness, the m paths of one permutation per layer (every candidate once), their
    gradients summed before one step; a step then costs m forward/backward passes. A standalone encoder has
    one path either way."""
    precision: str = "auto"
    """Arithmetic of the forward/backward: ``bf16`` autocast, ``fp32``, or ``auto`` (bf16 where native).

    Losses and GroupNorm stay fp32 either way (:mod:`autonav.utils.precision`)."""
    progress: bool = True
    """Show a tqdm progress bar."""

    def __post_init__(self) -> None:
        check_bounds(self)
        check_precision(self.precision)
        unknown = sorted(set(self.weights) - set(TASKS))
        if unknown:
            raise ConfigValueError(f"weights.{unknown[0]}", f"unknown task (known: {', '.join(TASKS)})")
        negative = [k for k, v in self.weights.items() if v < 0]
        if negative:
            raise ConfigValueError(f"weights.{negative[0]}", f"expected >= 0, got {self.weights[negative[0]]}")
        if not self.tasks:
            raise ConfigValueError("weights", "at least one task needs a positive weight")

    @property
    def tasks(self) -> list[str]:
        """Enabled tasks, in the order of §3.2."""
        return [t for t in TASKS if self.weights.get(t, 0.0) > 0]


@dataclass
class FramesConfig:
    """Stage 1 data: frames from expert and random-walk trajectories (train scenes) plus a val hold-out.

    The ``frames:`` section of an experiment, read by the search's and the retrain's Stage 1 (both collect
    with :func:`autonav.auxiliary.collect.collect_frames`)."""

    train_scenes: int = bounded(8, ge=1)
    """Scenes of the ``train`` split to collect from."""
    train_frames: int = bounded(4000, ge=1)
    """Frames collected from the train scenes in total."""
    val_scenes: int = bounded(2, ge=1)
    """Scenes of the ``val`` split for the held-out frames."""
    val_frames: int = bounded(512, ge=1)
    """Held-out frames in total."""
    workers: int = bounded(2, ge=1)
    """Collection worker processes (one simulator each)."""

    def __post_init__(self) -> None:
        check_bounds(self)
