"""Data parallelism over ``torch.distributed`` (redesign issue 14): one process per rank, as ``torchrun`` starts.

Synchronous data parallelism in the manner of DD-PPO (Wijmans et al. 2020, "DD-PPO: Learning Near-Perfect
PointGoal Navigators from 2.5 Billion Frames"): every rank holds the same weights, computes gradients on its
share of a step's batch, the gradients are averaged with one all-reduce, and every rank takes the same
optimiser step -- so the weights stay identical without ever being sent. Gloo on CPU, NCCL when CUDA is
available.

A process started without torchrun's environment (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``,
``MASTER_PORT``) is world size 1: :func:`init_distributed` is then a no-op and every helper here is the
identity, so a single process runs exactly as it did before this module existed.

Base layer: imports only torch, the standard library and :mod:`autonav.errors`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from typing import TypeVar

import torch
import torch.distributed as dist

from autonav.errors import ConfigError

T = TypeVar("T")

_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
"""What torchrun sets for every rank; without all of them a process is a world of one."""

TIMEOUT_ENV = "AUTONAV_DIST_TIMEOUT"
"""Seconds a rank waits in a collective (default 6 hours): the other ranks wait while rank 0 alone collects
a run's data or validates, which at paper scale takes longer than torch's 30-minute default."""


_SOLO = [0]
"""Depth of :func:`on_main` / :func:`main_first` bodies being run: inside one a rank works alone, so nested
calls just run their function (a collective there would wait for ranks that are not coming)."""


@contextmanager
def _solo() -> Iterator[None]:
    _SOLO[0] += 1
    try:
        yield
    finally:
        _SOLO[0] -= 1


@dataclass(frozen=True)
class DistContext:
    """Where this process stands: its rank among ``world_size`` processes, its rank on this machine
    (``local_rank``, the CUDA device it takes) and the collective backend (``""`` for a world of one)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str = ""

    @property
    def main(self) -> bool:
        """Rank 0: the one process that writes files (checkpoints, TensorBoard, outputs)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


SINGLE = DistContext()
"""The context of a process without torchrun."""


def context() -> DistContext:
    """The context of the initialised process group, or :data:`SINGLE` when there is none (or of size 1).

    Trainers read it rather than take it as an argument, so their signatures (and single-process callers)
    are unchanged."""
    if not (dist.is_available() and dist.is_initialized()):
        return SINGLE
    world = dist.get_world_size()
    if world == 1:
        return SINGLE
    return DistContext(rank=dist.get_rank(), world_size=world,
                       local_rank=int(os.environ.get("LOCAL_RANK", dist.get_rank())), backend=str(dist.get_backend()))


def init_distributed(backend: str | None = None) -> DistContext:
    """Join the process group torchrun describes in the environment; a no-op returning world size 1 without it.

    ``backend`` defaults to NCCL when CUDA is available (each rank on ``cuda:LOCAL_RANK``), else gloo. Calling
    it again in an initialised process returns the current context."""
    if dist.is_available() and dist.is_initialized():
        return context()
    if not all(name in os.environ for name in _ENV):
        return SINGLE
    rank, world, local = (int(os.environ[name]) for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    if world <= 1:
        return SINGLE
    if backend is None:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(local)
    timeout = timedelta(seconds=float(os.environ.get(TIMEOUT_ENV, 6 * 3600)))
    dist.init_process_group(backend=backend, rank=rank, world_size=world, timeout=timeout)
    return DistContext(rank=rank, world_size=world, local_rank=local, backend=backend)


def is_main() -> bool:
    """True on rank 0 and in a single process: the process that writes files."""
    return context().main


def barrier() -> None:
    """Wait for every rank (e.g. until rank 0 has written a file the others read); no-op in a world of one."""
    if context().distributed and not _SOLO[0]:
        dist.barrier()


def broadcast_object(obj: T) -> T:
    """Rank 0's ``obj`` on every rank (picklable objects: a sampled path, a decision); identity in a world of one."""
    if not context().distributed or _SOLO[0]:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def on_main(fn: Callable[[], T]) -> T:
    """``fn()`` run by rank 0 alone and its (picklable) result handed to every rank; in a world of one, ``fn()``.

    For work whose outcome every rank needs but only one should do: a validation whose score decides what
    is kept, a file written once. An exception on rank 0 is raised on every rank (the others do not hang
    in a collective); it must pickle, as :class:`autonav.errors.AutonavError` does. Every rank must call
    it at the same point; ``fn`` itself must not use collectives (nested calls run ``fn`` directly)."""
    if not context().distributed or _SOLO[0]:
        return fn()
    outcome: tuple[bool, object] = (True, None)
    if context().main:
        try:
            with _solo():
                outcome = (True, fn())
        except Exception as err:  # handed on, then raised here too
            outcome = (False, err if _picklable(err) else RuntimeError(f"rank 0: {type(err).__name__}: {err}"))
    ok, value = broadcast_object(outcome)
    if not ok:
        raise value  # type: ignore[misc]
    return value  # type: ignore[return-value]


def _picklable(obj: object) -> bool:
    import pickle

    try:
        pickle.dumps(obj)
    except Exception:
        return False
    return True


def main_first(fn: Callable[[], T]) -> T:
    """``fn()`` on rank 0, then on every other rank; returns each rank's own result.

    For idempotent compute-or-load steps (collect a data store, cache features, generate episodes): rank 0
    computes and writes the files, the others then call the same function, find the files complete and
    read them, so each rank holds its own objects without pickling them. An exception on rank 0 is raised
    on every rank before the others start."""
    if not context().distributed or _SOLO[0]:
        return fn()
    box: list[T] = []
    on_main(lambda: box.append(fn()))  # rank 0 computes; an error there is raised on every rank
    if box:
        return box[0]
    with _solo():
        return fn()


def all_reduce_gradients(parameters: Iterable[torch.nn.Parameter]) -> None:
    """Average ``.grad`` over the ranks in place, with one all-reduce of a flat buffer (DD-PPO's step).

    A parameter whose grad is None on a rank contributes zeros, so every rank passes the same buffer shape
    and every collective matches; a parameter that has a grad on no rank keeps ``grad = None`` everywhere
    (an op off the sampled SPOS path stays skipped by Adam), one that has it on some rank gets the average
    on all. The mean is over ranks, so the caller weights each rank's loss such that the mean of the rank
    gradients is the full-batch gradient (equal shares of a plain mean need no weight)."""
    ctx = context()
    if not ctx.distributed:
        return
    params = [p for p in parameters if p.requires_grad]
    if not params:
        return
    device = next((p.grad.device for p in params if p.grad is not None), params[0].device)
    sizes = [p.numel() for p in params]
    flat = torch.zeros(sum(sizes) + len(params), dtype=torch.float32, device=device)
    offset = 0
    for p, n in zip(params, sizes):
        if p.grad is not None:
            flat[offset:offset + n] = p.grad.detach().reshape(-1).to(device=device, dtype=torch.float32)
        offset += n
    flags = flat[offset:]
    flags.copy_(torch.tensor([p.grad is not None for p in params], dtype=torch.float32, device=device))
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat[:offset] /= ctx.world_size
    offset = 0
    for i, (p, n) in enumerate(zip(params, sizes)):
        if flags[i] > 0:
            mean = flat[offset:offset + n].view_as(p).to(dtype=p.dtype, device=p.device)
            if p.grad is None:
                p.grad = mean.clone()
            else:
                p.grad.copy_(mean)
        offset += n


def broadcast_module(*modules: torch.nn.Module) -> None:
    """Copy rank 0's parameters and buffers into every rank's ``modules``, in place (once, before training, as
    DDP does): ranks that built their models from different seeds then start from the same weights."""
    if not context().distributed:
        return
    with torch.no_grad():
        for module in modules:
            for tensor in module.state_dict().values():
                dist.broadcast(tensor, src=0)


def broadcast_buffers(*modules: torch.nn.Module) -> None:
    """Rank 0's buffers (BatchNorm running statistics) in every rank's ``modules``: one flat broadcast per
    dtype, as ``DistributedDataParallel(broadcast_buffers=True)`` does each step, so ranks whose BatchNorms
    see only their own share still evaluate and save alike. No-op in a world of one."""
    if not context().distributed:
        return
    by_dtype: dict[torch.dtype, list[torch.Tensor]] = {}
    for module in modules:
        for buffer in module.buffers():
            by_dtype.setdefault(buffer.dtype, []).append(buffer)
    with torch.no_grad():
        for buffers in by_dtype.values():
            flat = torch.cat([b.reshape(-1) for b in buffers])
            dist.broadcast(flat, src=0)
            offset = 0
            for b in buffers:
                b.copy_(flat[offset:offset + b.numel()].view_as(b))
                offset += b.numel()


def all_reduce_sum(values: torch.Tensor) -> torch.Tensor:
    """Sum of ``values`` over the ranks (a copy; the input in a world of one), e.g. a step's logged losses."""
    if not context().distributed:
        return values
    out = values.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out


class _SumOverRanks(torch.autograd.Function):
    """``all_reduce`` SUM with a gradient: the gradient of a sum over ranks is the sum of the rank gradients."""

    @staticmethod
    def forward(ctx: object, tensor: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        out = tensor.clone()
        dist.all_reduce(out, op=dist.ReduceOp.SUM)
        return out

    @staticmethod
    def backward(ctx: object, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        out = grad.contiguous().clone()
        dist.all_reduce(out, op=dist.ReduceOp.SUM)
        return out


class _GlobalBatchNorm:
    """Mixed in before a BatchNorm class: in training, with more than one rank, normalise with the statistics
    of the whole global batch and update the running statistics as one process on that batch would. The sum
    and the sum of squares go in one autograd all-reduce (one each way), the variance is E[x^2] - mean^2 in
    float64. ``torch.nn.SyncBatchNorm`` does the same but only
    for GPU inputs; this works on gloo too. Backward through the all-reduce sums every rank's gradient, so a
    rank's input gradient is that of the sum of the rank losses, and the gradient average that follows is the
    gradient of their mean. Every rank must hold an equal share (the global count is W times the local)."""

    def forward(self, input: torch.Tensor) -> torch.Tensor:  # noqa: A002 (BatchNorm's own name)
        ctx = context()
        bn: torch.nn.modules.batchnorm._BatchNorm = self  # type: ignore[assignment]
        if not (bn.training and ctx.distributed):
            return super().forward(input)  # type: ignore[misc]
        all_reduce = _SumOverRanks.apply
        bn._check_input_dim(input)
        dims = [0, *range(2, input.dim())]
        shape = [1, -1] + [1] * (input.dim() - 2)
        n = input.numel() // input.shape[1] * ctx.world_size
        # One all-reduce of (sum, sum of squares), accumulated in float64: each collective costs ~1.5 ms of
        # latency on gloo here, and a supernet path has dozens of BatchNorms (benchmarks/speed/distributed_speed.py)
        sums = all_reduce(torch.stack([input.sum(dims, dtype=torch.float64),
                                       (input * input).sum(dims, dtype=torch.float64)])) / n
        mean = sums[0]
        var = (sums[1] - mean * mean).clamp_min(0).to(input.dtype)
        mean = mean.to(input.dtype)
        centred = input - mean.view(shape)
        out = centred * torch.rsqrt(var + bn.eps).view(shape)
        if bn.affine:
            out = out * bn.weight.view(shape) + bn.bias.view(shape)
        if bn.track_running_stats and bn.running_mean is not None and bn.running_var is not None:
            with torch.no_grad():
                assert bn.num_batches_tracked is not None
                bn.num_batches_tracked.add_(1)
                factor = (1.0 / float(bn.num_batches_tracked)) if bn.momentum is None else bn.momentum
                bn.running_mean.mul_(1 - factor).add_(factor * mean.detach())
                bn.running_var.mul_(1 - factor).add_(factor * var.detach() * n / max(n - 1, 1))
        return out


_GLOBAL_CLASSES: dict[type, type] = {}


@contextmanager
def global_batch_norm(*modules: torch.nn.Module) -> Iterator[None]:
    """Within the block, every BatchNorm layer of ``modules`` normalises over the global batch
    (:class:`_GlobalBatchNorm`), so W ranks at B/W compute what one process computes at B; restored after.
    Nothing changes in a world of one (the layers fall back to their own forward)."""
    swapped: list[tuple[torch.nn.Module, type]] = []
    for module in modules:
        for layer in module.modules():
            cls = type(layer)
            if isinstance(layer, torch.nn.modules.batchnorm._BatchNorm) and not isinstance(layer, _GlobalBatchNorm):
                if cls not in _GLOBAL_CLASSES:
                    _GLOBAL_CLASSES[cls] = type(f"Global{cls.__name__}", (_GlobalBatchNorm, cls), {})
                layer.__class__ = _GLOBAL_CLASSES[cls]
                swapped.append((layer, cls))
    try:
        yield
    finally:
        for layer, cls in swapped:
            layer.__class__ = cls


def shard_indices(n: int, rank: int, world: int) -> range:
    """Rank ``rank``'s contiguous share of ``n`` items among ``world`` ranks; ``world`` must divide ``n``
    (equal shares, so averaging the rank gradients weights every item alike)."""
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"shard_indices: rank {rank} is not in a world of {world}")
    if n % world:
        raise ConfigError(f"batch of {n} cannot be split evenly over {world} ranks")
    share = n // world
    return range(rank * share, (rank + 1) * share)


def check_divisible(field: str, value: int, world: int) -> None:
    """A one-line :class:`ConfigError` when ``world`` ranks cannot share ``value`` (e.g. a batch size) evenly."""
    if world > 1 and value % world:
        raise ConfigError(f"{field} = {value} is not divisible by the world size {world} "
                          f"(torchrun --nproc-per-node); choose a {field} that is a multiple of {world}")


def destroy() -> None:
    """Leave the process group (end of a torchrun process or of a test); no-op when there is none."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


__all__ = ["DistContext", "SINGLE", "TIMEOUT_ENV", "all_reduce_gradients", "all_reduce_sum", "barrier",
           "broadcast_buffers", "broadcast_module", "broadcast_object", "check_divisible", "context", "destroy",
           "global_batch_norm", "init_distributed", "is_main", "main_first", "on_main", "shard_indices"]
