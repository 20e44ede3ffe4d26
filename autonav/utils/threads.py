"""The thread policy: the one place that sets torch's intra-op threads (issue 12, item 2).

A run that starts ``P`` processes (itself included) on ``C`` cores gives each ``C // P`` threads when
that is at least :data:`MIN_PARALLEL_THREADS`, else 1; so threads x processes <= cores whenever P <= C:
OpenMP threads that outnumber the cores spin against each other and a Stage 1 step slowed from 218 ms
to 0.75-2.4 s. Worker processes (data, env, eval workers) run 1 thread: they are counted in ``P`` and
spend their time in the renderer.

``OMP_WAIT_POLICY=PASSIVE`` makes idle OpenMP threads sleep instead of spinning for ~300k iterations
after every parallel region. On this 2-core machine with other users' jobs running (load average 6-7,
benchmarks/speed/stage1_speed.py) a bf16 Stage 1 step at 2 threads took 1.7-3.5 s with default waits,
0.78-2.8 s with PASSIVE, and 0.26-0.28 s at 1 thread; a rollout's learner at 2 spinning threads beside 2 env workers
made 42-72 env steps/s against 240 at 1 thread (benchmarks/speed/rollout_speed.py). So PASSIVE is set for
every process started from here on (libgomp reads it once, at load time: it reaches the current process
only when set before ``import torch``, which ``autonav.cli`` does), and on a shared machine
``--threads 1`` is the faster choice even for a lone process.

Overrides, strongest first: ``--threads N`` (``autonav --threads N COMMAND``, stored in the environment
variable ``AUTONAV_THREADS`` so spawned processes see it too), then a config value passed as
``threads=``, then the rule above.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

THREADS_ENV = "AUTONAV_THREADS"
"""Environment variable carrying the ``--threads`` override (also settable by hand)."""

CHILD_ENV = {"OMP_WAIT_POLICY": "PASSIVE"}
"""What child processes inherit (``setdefault``: a value the user exported wins)."""

WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", **CHILD_ENV}
"""Environment of a worker process: one thread from the start, before torch is imported."""


MIN_PARALLEL_THREADS = 4
"""Fewer threads per process than this and the policy gives 1. Our ops are small (64x64 images, batches
of 32): on this 2-core machine 2 threads (``OMP_WAIT_POLICY=PASSIVE``) were slower than 1 even with the
machine to themselves, for a bf16 Stage 1 step (165 against 124 ms; 786 against 171 ms next to a busy
2-thread process; ``benchmarks/speed/stage1_speed.py --variants new new-spin new-1thr``). With spinning waits
2 threads gained 7 % quiet and lost 16x beside a busy process. Larger per-process shares (a big machine) keep the plain ``C // P``; ``--threads`` overrides."""


EVAL_ENVS = 0
"""Default envs of a batched evaluation or DAgger collection (:func:`autonav.evaluation.evaluate_batched`);
0 plays whole episodes per worker instead. On a 2-core CPU the per-episode layout was the faster one
(benchmarks/speed/eval_speed.py, quiet: 392 env steps/s against 264-330 for the 2x1 to 1x8 batched layouts): each worker
keeps its core busy rendering and encoding, while a batched step leaves the cores idle in turn, and
batching the CPU encoder saves little per frame. Batch on a GPU,
where one forward for all envs is what pays (``--envs``, ``validation.envs``, ``dagger.envs``)."""


def available_cores() -> int:
    """Cores this process may run on (its affinity mask, e.g. under ``taskset`` or a container)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def threads_override() -> int | None:
    """The ``--threads`` value, if one was given (read from ``AUTONAV_THREADS``)."""
    value = os.environ.get(THREADS_ENV)
    if not value:
        return None
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"{THREADS_ENV}: expected a positive integer, got {value!r}")
    return int(value)


def set_threads_override(threads: int | None) -> None:
    """Record ``--threads`` (None clears it) for this process and every process it starts."""
    if threads is None:
        os.environ.pop(THREADS_ENV, None)
        return
    if threads < 1:
        raise ValueError(f"--threads: expected >= 1, got {threads}")
    os.environ[THREADS_ENV] = str(threads)


def plan_threads(processes: int = 1, cores: int | None = None, threads: int | None = None) -> int:
    """Intra-op threads for each of ``processes`` concurrent processes: ``max(1, cores // processes)``.

    ``threads`` (a config value) replaces the rule, and ``--threads`` replaces both.
    """
    if processes < 1:
        raise ValueError(f"processes: expected >= 1, got {processes}")
    chosen = threads_override() or threads
    if chosen is not None:
        if chosen < 1:
            raise ValueError(f"threads: expected >= 1, got {chosen}")
        return chosen
    share = (cores or available_cores() // local_ranks()) // processes
    return share if share >= MIN_PARALLEL_THREADS else 1


def local_ranks() -> int:
    """Processes torchrun started on this machine (``LOCAL_WORLD_SIZE``; 1 without torchrun): they share its
    cores, so each rank plans with its share."""
    value = os.environ.get("LOCAL_WORLD_SIZE", "1")
    return max(1, int(value)) if value.isdigit() else 1


def configure_threads(processes: int = 1, threads: int | None = None) -> int:
    """Apply the policy to this (main) process; returns the thread count it set.

    ``processes``: how many processes run at once, this one included (e.g. 1 + env workers).
    Also sets :data:`CHILD_ENV` for the processes started afterwards.
    """
    import torch  # here, not at the top: autonav.cli imports this module before torch may load

    n = plan_threads(processes, threads=threads)
    torch.set_num_threads(n)
    for key, value in CHILD_ENV.items():
        os.environ.setdefault(key, value)
    return n


@contextmanager
def stage_threads(threads: int | None = None) -> Iterator[int]:
    """Run one training stage at the thread count the policy gives a lone process, then restore the count.

    Why: a stage that starts env workers lowers this process's count (:func:`configure_threads`), and the
    thread count changes the order of float sums. A benchmark that retrains seed after seed in one process
    then trained seed 1's Stage 1 at 1 thread after seed 0's PPO, and a standalone retrain of seed 1 at 2:
    the same config and seed gave different weights (issue 11, item 7).
    """
    import torch

    before = torch.get_num_threads()
    count = plan_threads(1, threads=threads)
    torch.set_num_threads(count)
    try:
        yield count
    finally:
        torch.set_num_threads(before)


def configure_worker() -> None:
    """Call first thing in a worker process (pool initializer, env worker): 1 thread, no spinning."""
    import torch

    for key, value in WORKER_ENV.items():
        os.environ.setdefault(key, value)
    torch.set_num_threads(1)


def set_process_env() -> None:
    """Export :data:`CHILD_ENV` now; before ``import torch`` it also reaches this process's libgomp."""
    for key, value in CHILD_ENV.items():
        os.environ.setdefault(key, value)
