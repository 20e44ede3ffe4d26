"""Stage 1 training loop (AN-Eq. 10): auxiliary pretraining of a supernet (SPOS) or of one fixed encoder.

Each iteration:

1. take the next batch of frame pairs from the shard stream and augment it (flip / colour jitter);
2. supernet: sample one path uniformly, a_i ~ U (AN-Eq. 10); standalone encoder: its only path;
3. encode both frames of every pair, compute the enabled losses (AN-Eq. 4-8) and their weighted sum (AN-Eq. 9),
   in bf16 autocast where ``config.precision`` resolves to it (losses and GroupNorm stay fp32);
4. ``zero_grad(set_to_none=True)``, backward, Adam step. Ops off the sampled path keep ``grad = None``,
   and Adam skips such parameters entirely, so momentum and weight decay do not drift them (SPOS).

Everything random is either seeded from ``config.seed`` (data order, path sampling, augmentation, head
initialisation) or saved in the checkpoint (torch's global RNG state, the training
generator, the stream position), so ``resume=True`` after an interruption ends at exactly the weights of an
uninterrupted run with the same seed. The loop is :class:`autonav.utils.training.TrainingLoop` (checkpoint
kind ``supernet`` or ``encoder``; evaluation is its validation, every ``eval_every`` steps and at the end).

Files under ``out_dir``: ``checkpoint.pt`` (latest, atomic), ``encoder.pt`` and ``heads.pt`` (final
weights), ``tb/`` (TensorBoard scalars), ``eval/`` (metrics JSON and PNG grids).

**Data parallel** (redesign issue 14; under ``torchrun``, :mod:`autonav.utils.distributed`). ``batch_size`` is
the global batch B; the world size W must divide it (else a one-line :class:`~autonav.errors.ConfigError`).
Every rank reads the same stream batch and augments it with the same seeded generator, then keeps its
contiguous share of B/W pairs (:func:`~autonav.utils.distributed.shard_indices`), so the generator -- and
with it the SPOS path of step 2 -- is identical on every rank without any communication. Each loss term is
scaled by W * (its valid elements in the share) / (its valid elements in the batch), so the mean of the rank
gradients, one all-reduce (:func:`~autonav.utils.distributed.all_reduce_gradients`, DD-PPO's synchronous
step, Wijmans et al. 2020), is the gradient of the full-batch loss: W ranks at B/W train the weights of one
process at B, up to float rounding (fp32; bf16 autocast rounds a share differently from the whole batch),
BatchNorm layers (the decoders') normalising over the global batch
(:func:`~autonav.utils.distributed.global_batch_norm`; ``global_batch_norm: false`` keeps per-rank
statistics, which is faster where collectives are slow and no longer exact). The one exception is
``center_prediction``, whose centring mean is taken over the rank's share. Plain all-reduce rather than ``DistributedDataParallel``: SPOS
leaves every op off the sampled path without a gradient, which DDP's bucketed hooks must be told about
(``find_unused_parameters``, a graph walk per step), and whether such an op then keeps ``grad = None`` (so
Adam skips it) would rest on DDP's handling of unused parameters; the flat all-reduce keeps ``grad = None``
exactly where one process would. Only rank 0 writes files (checkpoints, TensorBoard, ``eval/``,
``encoder.pt``, ``heads.pt``); every rank evaluates (the same computation, so no state diverges), resumes
from the same checkpoint and starts from rank 0's weights (broadcast once). Each rank still reads the whole
batch from the stream: sharding the reads is left for later.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.tensorboard import SummaryWriter

from autonav.auxiliary.batch import PairBatch, augment, pairs_from_numpy
from autonav.auxiliary.config import AuxiliaryConfig
from autonav.auxiliary.evaluate import (
    depth_far,
    encode,
    evaluate_auxiliary,
    pair_stream,
    training_mean_depth,
)
from autonav.auxiliary.heads import AuxiliaryHeads
from autonav.auxiliary.losses import total_loss
from autonav.config import to_dict
from autonav.data.shards import FrameShards
from autonav.errors import ArchitectureError, CheckpointError, ConfigError
from autonav.search_space.strategies import UniformPath, fair_paths
from autonav.utils.checkpoint import atomic_write_json, save_checkpoint
from autonav.utils.distributed import (
    all_reduce_gradients,
    all_reduce_sum,
    barrier,
    broadcast_buffers,
    broadcast_module,
    check_divisible,
    context,
    global_batch_norm,
    shard_indices,
)
from autonav.utils.precision import autocast_context, fp32_modules, resolve_precision
from autonav.utils.training import StepCallback, TrainingLoop

CHECKPOINT = "checkpoint.pt"
# Settings that change what a step computes: a resumed run must use the values it was started with.
_RESUME_KEYS = ("batch_size", "lr", "weight_decay", "weights", "decoder_width", "decoder_bilinear_levels",
                "head_hidden", "center_prediction", "hflip", "color_jitter", "mask_collisions", "buffer_shards", "seed",
                "precision")
_BEFORE_KEY = {"decoder_bilinear_levels": 0, "precision": "fp32"}
"""What a checkpoint written before a key existed computed with."""


@dataclass
class AuxiliaryResult:
    """What Stage 1 produced; the models are the trained objects themselves (in train mode)."""

    model: nn.Module
    """The supernet or standalone encoder that was trained (same object that was passed in)."""
    heads: AuxiliaryHeads
    iterations: int
    out_dir: Path
    checkpoint: Path
    encoder_path: Path
    """``encoder.pt``: ``{"model": state_dict, "kind", "iterations", "config"}``."""
    heads_path: Path
    precision: str
    """``bf16`` or ``fp32``: what ``config.precision`` resolved to on this machine."""
    losses: dict[str, float]
    """Mean of each loss (and ``total``) over the last ``log_every`` steps."""
    history: list[dict[str, float]] = field(default_factory=list)
    """One entry per logged step: ``iteration`` and the window means."""
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    """One entry per evaluation: ``iteration``, ``model``/``arch`` and the metrics."""


def is_supernet(model: nn.Module) -> bool:
    """A supernet takes an explicit path: it exposes ``num_choices`` (one count per searchable layer)."""
    return hasattr(model, "num_choices")


def sample_path(supernet: nn.Module, generator: torch.Generator) -> list[int]:
    """One architecture a_i ~ U (AN-Eq. 10): the search space's SPOS strategy, drawing from ``generator``."""
    return [choice.indices[0] for choice in UniformPath(generator=generator).sample(supernet)]  # type: ignore[arg-type]


def distinct_paths(supernet: nn.Module, count: int, seed: int) -> list[list[int]]:
    """``count`` uniformly drawn paths without repeats (fewer if the space is smaller), for evaluation."""
    generator = torch.Generator().manual_seed(seed)
    total = math.prod(int(n) for n in supernet.num_choices)
    paths: list[list[int]] = []
    while len(paths) < min(count, total):
        path = sample_path(supernet, generator)
        if path not in paths:
            paths.append(path)
    return paths


def probe_encoder(model: nn.Module, in_channels: int, image_size: Sequence[int]) -> tuple[int, tuple[int, int], int]:
    """(feature-map channels, feature-map size, feature dim) from one dummy forward in eval mode.

    Eval mode, so the probe leaves BatchNorm statistics untouched; the RNG is forked so it consumes nothing.
    """
    arch = [0] * len(model.num_choices) if is_supernet(model) else None
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad(), torch.random.fork_rng():
            out = encode(model, torch.zeros(2, in_channels, *image_size), arch)
    except RuntimeError as err:
        raise ArchitectureError(
            f"encoder does not accept {in_channels}x{image_size[0]}x{image_size[1]} RGB-D input "
            f"(build it with in_channels={in_channels}): {str(err).splitlines()[0]}") from None
    finally:
        model.train(was_training)
    if not (hasattr(out, "feature_map") and hasattr(out, "feature")):
        raise ArchitectureError(f"encoder returned {type(out).__name__}; expected an EncoderOutput(feature_map, feature)")
    fmap, feat = out.feature_map, out.feature
    return int(fmap.shape[1]), (int(fmap.shape[2]), int(fmap.shape[3])), int(feat.shape[1])


def build_heads(model: nn.Module, config: AuxiliaryConfig, image_size: Sequence[int], in_channels: int = 4) -> AuxiliaryHeads:
    """Decoders sized from the encoder's output, initialised from ``config.seed`` without touching global RNG."""
    channels, fsize, dim = probe_encoder(model, in_channels, image_size)
    with torch.random.fork_rng():
        torch.manual_seed(config.seed)
        return AuxiliaryHeads(config.tasks, channels, fsize, dim, image_size, config.decoder_width, config.head_hidden,
                              config.center_prediction, config.decoder_bilinear_levels)


def _rng_state(generator: torch.Generator) -> dict[str, Any]:
    """The RNG streams Stage 1 draws from: torch's global one and its own batch generator.

    Why not numpy's or Python's global state: nothing in Stage 1 draws from them, and they are not seeded, so
    storing them made two identical runs differ in ``aux/checkpoint.pt`` (compare_run_folders said DIFFERENT).
    """
    return {"torch": torch.get_rng_state(), "generator": generator.get_state()}


def _set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    """Restore :func:`_rng_state`; the numpy/Python states of older checkpoints are ignored (never drawn from)."""
    torch.set_rng_state(state["torch"])
    generator.set_state(state["generator"])


def _check_resume(state: dict[str, Any], config: AuxiliaryConfig, data: FrameShards, path: Path) -> None:
    saved = state.get("config", {})
    now = to_dict(config)
    for key in _RESUME_KEYS:
        before = saved.get(key, _BEFORE_KEY.get(key))
        if before != now[key]:
            raise CheckpointError(f"{path}: config.{key} was {before!r} when this run started, now "
                                  f"{now[key]!r} (use the original value or a fresh out_dir)")
    if state.get("data_frames") != data.num_frames:
        raise CheckpointError(f"{path}: trained on {state.get('data_frames')} frames, data now has "
                              f"{data.num_frames} (use the same frame store)")


_LOSS_MASK = {"depth": "depth_valid", "normals": "normals_valid", "egomotion": "pair_valid",
              "prediction": "pair_valid"}
"""The mask each masked-mean loss of :meth:`AuxiliaryHeads.losses` averages over (others: every element)."""


def shard_batch(batch: PairBatch, rank: int, world: int) -> tuple[PairBatch, dict[str, float]]:
    """Rank ``rank``'s share of ``batch`` and the scale of each loss term on it (module docstring):
    W * valid elements in the share / valid elements in the batch, 1 where the batch has none (the loss is 0)."""
    rows = shard_indices(batch.size, rank, world)
    part = slice(rows.start, rows.stop)
    share = replace(batch, **{f.name: getattr(batch, f.name)[part] for f in fields(batch)})
    scales: dict[str, float] = {}
    for name, mask in _LOSS_MASK.items():
        total = float(getattr(batch, mask).sum())
        scales[name] = world * float(getattr(share, mask).sum()) / total if total > 0 else 1.0
    return share, scales


def _load_into(module: nn.Module, weights: dict[str, Any], what: str, path: Path) -> None:
    try:
        module.load_state_dict(weights)
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(f"{path}: {what} weights do not match ({str(err).splitlines()[0]})") from None


@dataclass
class _Learner:
    """What one auxiliary step updates: the model and its heads, their optimiser and RNG, and the settings."""

    model: nn.Module
    heads: AuxiliaryHeads
    params: list[nn.Parameter]
    optimizer: torch.optim.Optimizer
    generator: torch.Generator
    config: AuxiliaryConfig
    precision: str
    device: torch.device
    supernet: bool

    def losses(self, batch: PairBatch, arch: list[int] | None, batch_norm: Any = None) -> dict[str, torch.Tensor]:
        """AN-Eq. 4-8 on ``batch`` through path ``arch`` (None: the standalone encoder), in fp32 where it
        matters; ``batch_norm``: a context for the BatchNorm layers (the global batch under torchrun)."""
        with autocast_context(self.precision, self.device), fp32_modules(self.model, self.heads), \
                batch_norm or nullcontext():
            out = encode(self.model, batch.encoder_input(), arch)
            return self.heads.losses(out.feature_map, out.feature, batch)


def _step(learner: _Learner, stream: Any, far: float, dist: Any) -> dict[str, float]:
    """One step of AN-Eq. 10: a batch of pairs, augmented; a path ``a_i ~ U`` for a supernet (every candidate
    once under ``sampling: fair``: :func:`_fair_step`); one optimiser step. Under torchrun each rank trains on
    its share of the batch (:func:`_sharded_step`). The step's loss values."""
    config = learner.config
    batch = pairs_from_numpy(stream.next_batch(), far, config.mask_collisions)
    batch = augment(batch, learner.generator, flip=config.hflip, jitter=config.color_jitter)
    if learner.supernet and config.sampling == "fair":  # FairNAS: every candidate once, one optimiser step
        return _fair_step(learner, batch)
    arch = sample_path(learner.model, learner.generator) if learner.supernet else None  # the same on every rank
    if dist.distributed:
        return _sharded_step(learner, batch, arch, dist)
    learner.optimizer.zero_grad(set_to_none=True)  # unsampled ops keep grad None: no Adam step for them
    losses = learner.losses(batch, arch)
    loss = total_loss(losses, config.weights)  # AN-Eq. 9
    loss.backward()
    learner.optimizer.step()
    return {k: float(v.detach()) for k, v in losses.items()} | {"total": float(loss.detach())}


def _sharded_step(learner: _Learner, batch: PairBatch, arch: list[int] | None, dist: Any) -> dict[str, float]:
    """One step on this rank's share of ``batch``: losses scaled so that their rank mean is the full-batch mean,
    gradients all-reduced, one optimiser step; the logged losses are the rank means."""
    config, model, heads = learner.config, learner.model, learner.heads
    batch, scales = shard_batch(batch, dist.rank, dist.world_size)
    learner.optimizer.zero_grad(set_to_none=True)
    # BatchNorm (the decoders') over the global batch while training on shares; evaluation, where every
    # rank sees the same frames, keeps the plain layers
    losses = learner.losses(batch, arch, global_batch_norm(model, heads) if config.global_batch_norm else None)
    losses = {k: v * scales.get(k, 1.0) for k, v in losses.items()}  # rank mean of these = full-batch mean
    total_loss(losses, config.weights).backward()
    all_reduce_gradients(learner.params)
    learner.optimizer.step()
    if not config.global_batch_norm:  # per-rank statistics: every rank keeps rank 0's, as DDP does
        broadcast_buffers(model, heads)
    names = list(losses)
    means = all_reduce_sum(torch.stack([losses[k].detach().float() for k in names])) / dist.world_size
    logged = dict(zip(names, means))
    return {k: float(v) for k, v in logged.items()} | {"total": float(total_loss(logged, config.weights))}


def _fair_step(learner: _Learner, batch: PairBatch) -> dict[str, float]:
    """One FairNAS step (auxiliary.sampling: fair): the gradients of the ``m`` strictly fair paths on this
    batch summed (each loss divided by ``m``, so the step is their mean), then one Adam step. One process
    only (refused under torchrun by the config check)."""
    paths = fair_paths(learner.model.num_choices, learner.generator)
    learner.optimizer.zero_grad(set_to_none=True)
    logged: dict[str, float] = {}
    for arch in paths:
        losses = learner.losses(batch, arch)
        loss = total_loss(losses, learner.config.weights) / len(paths)  # AN-Eq. 9, averaged over the fair paths
        loss.backward()
        for k, v in losses.items():
            logged[k] = logged.get(k, 0.0) + float(v.detach()) / len(paths)
        logged["total"] = logged.get("total", 0.0) + float(loss.detach())
    learner.optimizer.step()
    return logged


@dataclass
class _Stage1Run:
    """The parts of one :func:`train_auxiliary` run the loop hands back and forth: what its checkpoint holds
    (:meth:`state`, :meth:`load`) and its periodic evaluation (:meth:`evaluate`)."""

    learner: _Learner
    data: FrameShards
    stream: Any
    kind: str
    """``supernet`` or ``encoder``: the checkpoint's kind."""
    out_dir: Path
    eval_shards: FrameShards | None = None
    mean_depth: float = float("nan")
    """The training frames' mean depth, the evaluation's constant-depth baseline."""
    writer: Any = None
    evaluations: list[dict[str, Any]] = field(default_factory=list)

    @property
    def checkpoint(self) -> Path:
        return self.out_dir / CHECKPOINT

    def state(self) -> dict[str, Any]:
        learner = self.learner
        return {"config": to_dict(learner.config), "data_frames": self.data.num_frames,
                "model": learner.model.state_dict(), "heads": learner.heads.state_dict(),
                "optimizer": learner.optimizer.state_dict(), "rng": _rng_state(learner.generator),
                "stream": self.stream.state_dict(), "evaluations": self.evaluations}

    def load(self, state: dict[str, Any]) -> None:
        learner, path = self.learner, self.checkpoint
        _check_resume(state, learner.config, self.data, path)
        _load_into(learner.model, state["model"], self.kind, path)
        _load_into(learner.heads, state["heads"], "heads", path)
        try:
            learner.optimizer.load_state_dict(state["optimizer"])
        except (ValueError, KeyError) as err:
            raise CheckpointError(f"{path}: optimiser state does not match ({err})") from None
        self.stream.load_state_dict(state["stream"])
        _set_rng_state(state["rng"], learner.generator)
        self.evaluations[:] = state.get("evaluations", [])

    def evaluate(self, iteration: int) -> dict[str, float]:
        """Metrics and a PNG grid per evaluated path; recorded here (``evaluations``), so the loop logs nothing."""
        assert self.eval_shards is not None
        learner, config, main = self.learner, self.learner.config, context().main
        archs: list[list[int] | None] = [None]
        if learner.supernet:
            # the same paths at every evaluation, drawn from their own seed, not from the training RNG
            archs = list(distinct_paths(learner.model, max(1, config.eval_paths), config.seed + 1_000_003))
        for j, arch in enumerate(archs):
            metrics = evaluate_auxiliary(
                learner.model, learner.heads, self.eval_shards, mean_depth=self.mean_depth, arch=arch,
                max_frames=config.eval_frames, calibration=self.data if learner.supernet else None,
                calibration_batches=config.bn_calibration_batches, calibration_batch_size=config.batch_size,
                grid_path=self.out_dir / "eval" / f"grid_{iteration:07d}_{j}.png" if main else None,
                grid_frames=config.grid_frames, mask_collisions=config.mask_collisions, seed=config.seed)
            self.evaluations.append({"iteration": iteration, "model": self.kind, "arch": arch, **metrics})
            if self.writer is not None:
                for name, value in metrics.items():
                    self.writer.add_scalar(f"eval{j}/{name}", value, iteration)
        if main:
            atomic_write_json(self.out_dir / "eval" / "metrics.json", self.evaluations)
        return {}


def train_auxiliary(
    encoder_or_supernet: nn.Module,
    config: AuxiliaryConfig,
    data: FrameShards | str | Path,
    out_dir: str | Path,
    resume: bool = False,
    *,
    eval_data: FrameShards | str | Path | None = None,
    callback: StepCallback | None = None,
) -> AuxiliaryResult:
    """Train ``encoder_or_supernet`` and fresh decoders on the auxiliary tasks (module docstring).

    ``data`` is the training frame store; ``eval_data`` (held-out ``val`` frames) enables evaluation every
    ``config.eval_every`` steps and at the end, with a PNG grid each time. ``resume=True`` continues from
    ``out_dir/checkpoint.pt`` when it exists (else starts fresh); without it a run starts from scratch and
    overwrites the folder's outputs. ``callback(iteration, losses)`` runs after every step (loss values of
    that step); it may raise to stop the run -- the last checkpoint stays valid.
    """
    model = encoder_or_supernet
    data = data if isinstance(data, FrameShards) else FrameShards(data)
    eval_shards = None if eval_data is None else (eval_data if isinstance(eval_data, FrameShards) else FrameShards(eval_data))
    dist = context()  # world size 1 without torchrun: every distributed branch below is skipped
    check_divisible("auxiliary.batch_size", config.batch_size, dist.world_size)
    if dist.distributed and config.sampling == "fair":
        raise ConfigError("auxiliary.sampling: fair runs in one process; use uniform under torchrun")
    out_dir = Path(out_dir)
    if dist.main:
        out_dir.mkdir(parents=True, exist_ok=True)
    image_size = data.image_size
    if image_size is None:
        raise ConfigError(f"{data.root}: index has no image_size")
    far = depth_far(data)
    supernet = is_supernet(model)
    kind = "supernet" if supernet else "encoder"

    heads = build_heads(model, config, image_size)
    device = next(heads.parameters()).device
    precision = resolve_precision(config.precision, device)
    model.train()
    heads.train()
    # The supernet's architecture logits (beta) belong to the search stage, not to AN-Eq. 10.
    encoder_params = model.weight_parameters() if hasattr(model, "weight_parameters") else list(model.parameters())
    params = list(encoder_params) + list(heads.parameters())
    optimizer = torch.optim.Adam(params, lr=config.lr, weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(config.seed)
    stream = pair_stream(data, config.batch_size, config.seed, buffer_shards=config.buffer_shards)
    learner = _Learner(model, heads, params, optimizer, generator, config, precision, device, supernet)
    run = _Stage1Run(learner, data, stream, kind, out_dir, eval_shards)
    loop = TrainingLoop(kind, run.checkpoint, config.iterations, log_every=config.log_every,
                        checkpoint_every=config.checkpoint_every, validate_every=config.eval_every, prefix="loss",
                        progress=config.progress, desc=f"aux {kind}", main=dist.main)
    if resume:
        loop.resume(run.load)
    broadcast_module(model, heads)  # every rank starts from rank 0's weights (a no-op for one process)
    if eval_shards is not None:
        run.mean_depth = training_mean_depth(data)
    run.writer = loop.writer = (SummaryWriter(str(out_dir / "tb"), purge_step=loop.iteration or None) if dist.main
                                else None)
    try:
        loop.run(lambda: _step(learner, stream, far, dist), run.state, None if eval_shards is None else run.evaluate,
                 callback)
    finally:
        if run.writer is not None:
            run.writer.close()
    encoder_path, heads_path = _save_outputs(run, precision)
    return AuxiliaryResult(
        model=model, heads=heads, iterations=config.iterations, out_dir=out_dir, checkpoint=run.checkpoint,
        precision=precision,
        encoder_path=encoder_path, heads_path=heads_path,
        losses=loop.last, history=loop.history, evaluations=run.evaluations,
    )


def _save_outputs(run: _Stage1Run, precision: str) -> tuple[Path, Path]:
    """Rank 0 writes the trained encoder (or supernet) and heads; every rank returns once they are there."""
    learner, config = run.learner, run.learner.config
    encoder_path, heads_path = run.out_dir / "encoder.pt", run.out_dir / "heads.pt"
    meta = {"kind": run.kind, "iterations": config.iterations, "config": to_dict(config), "precision": precision}
    if context().main:
        save_checkpoint(encoder_path, {"model": learner.model.state_dict(), **meta})
        save_checkpoint(heads_path, {"heads": learner.heads.state_dict(), "tasks": learner.heads.tasks, **meta})
    barrier()
    return encoder_path, heads_path
