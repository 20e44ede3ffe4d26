"""DAgger's round machinery, one for every agent kind (the stage driver is
:func:`autonav.retrain.shared.run_dagger_stage`; each kind's module keeps only its rollout, its labels and
its shard format: :mod:`autonav.retrain.dagger`, :mod:`autonav.topological.dagger`).

- :func:`mixing_rate`: the expert's share of executed actions in round ``i``;
- :func:`weights_digest` and :func:`save_collector`: the digest that names the policy collecting a round,
  and the round's ``collector.pt`` written once and checked on resume;
- :func:`existing_round`: a round's index, refused when another policy or other settings collected it;
- :func:`collect_round_shards`: one round's collection, for every kind: reuse a complete round, collect
  the missing or torn shards (dealt out over the ranks under torchrun), then index them;
- :func:`run_shard_jobs`: a round's missing shards, in spawned workers or in this process.
"""

from __future__ import annotations

import dataclasses
import hashlib
import multiprocessing as mp
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from autonav.data.collect import describe_difference
from autonav.data.shards import read_index, write_index
from autonav.errors import ConfigError
from autonav.retrain.agent import state_digest
from autonav.utils.distributed import barrier, context, on_main


def mixing_rate(round_index: int, beta: float, beta_decay: float) -> float:
    """``beta_i = beta * beta_decay ** (i - 1)``: the expert's share of executed actions in round ``i`` (1-based)."""
    if round_index < 1:
        raise ValueError(f"round_index: expected >= 1, got {round_index}")
    return float(beta * beta_decay ** (round_index - 1))


def weights_digest(*modules: torch.nn.Module, extra: str = "") -> str:
    """One digest of the weights an agent acts with (each module's state digest, then ``extra``)."""
    joint = hashlib.sha256()
    for module in modules:
        joint.update(state_digest(module).encode())
    joint.update(extra.encode())
    return joint.hexdigest()


def save_collector(path: Path, digest: str, saved_digest: Callable[[Path], str], save: Callable[[Path], None]) -> str:
    """Write a round's collecting agent (``save(path)``) and return its ``digest``; a resumed round must find
    the same agent there (``saved_digest(path)``)."""
    if path.is_file():
        saved = saved_digest(path)
        if saved != digest:
            raise ConfigError(f"{path}: this DAgger round was collected by another policy (digest {saved[:12]}, "
                              f"this run's is {digest[:12]}); use another --out")
        return digest
    save(path)
    return digest


def existing_round(data_dir: Path, round_index: int, provenance: dict[str, Any]) -> dict[str, Any] | None:
    """The index of a round already (partly) collected in ``data_dir``, or None; :class:`ConfigError` if another
    policy (``provenance["collector_digest"]``) or other settings collected it."""
    if not (data_dir / "index.json").is_file():
        return None
    index = read_index(data_dir)
    old, digest = index.get("provenance", {}), str(provenance["collector_digest"])
    if old.get("collector_digest") != digest:
        raise ConfigError(f"{data_dir}: DAgger round {round_index} was collected by another policy "
                          f"(digest {str(old.get('collector_digest'))[:12]}, this run's is {digest[:12]}); "
                          "use another --out")
    changed = describe_difference(old, provenance)  # the shard writer's one provenance comparison
    if changed is not None:
        raise ConfigError(f"{data_dir}: DAgger round {round_index} was collected with other settings "
                          f"({changed}); use another --out")
    return index


def collect_round_shards(data_dir: Path, round_index: int, provenance: dict[str, Any],
                         jobs: Callable[[], Sequence[Any]], whole: Callable[[Path], bool],
                         collect: Callable[[list[Any], Callable[[int], None]], None],
                         entry: Callable[[Any], dict[str, Any]],
                         progress: bool | Callable[[int, int], None] | None = None) -> Path:
    """Collect (or finish collecting) one DAgger round into ``data_dir``; refuse data another policy collected.

    A complete round (:func:`existing_round` with ``provenance``, every shard ``whole``) is reused as it is.
    Otherwise the round's ``jobs()`` (each with a shard ``path``) are planned, torn shards deleted, and
    ``collect(todo, written)`` makes the missing ones (``written(k)`` once ``k`` of them are written); under
    torchrun they are dealt out over the ranks (rank r takes every W-th). Rank 0 decides every branch, and
    writes the index (one ``entry(job)`` per shard) once every shard is there. ``progress``: True shows a
    tqdm bar over the shards, a callable gets ``progress(done, total)``.
    """

    def complete() -> bool:
        index = existing_round(data_dir, round_index, provenance)
        return bool(index is not None and index.get("complete")
                    and all(whole(data_dir / s["file"]) for s in index["shards"]))

    if on_main(complete):  # rank 0's view, so every rank takes the same branch
        return data_dir
    planned = list(jobs())

    def start() -> list[str]:
        data_dir.mkdir(parents=True, exist_ok=True)
        write_index(data_dir, shards=[], fields={}, image_size=None, provenance=provenance, complete=False)
        for job in planned:  # a torn shard (truncated, or a crash outside the atomic write) is collected again
            if Path(job.path).is_file() and not whole(Path(job.path)):
                Path(job.path).unlink()
        return [j.path for j in planned if not Path(j.path).is_file()]

    missing = set(on_main(start))  # decided before any rank writes a shard
    ranks, done = context(), len(planned) - len(missing)
    bar = tqdm(total=len(planned), initial=done, desc=f"dagger round {round_index}", unit="shard", leave=False,
               disable=progress is not True)

    def written(k: int) -> None:
        if callable(progress):
            progress(done + k, len(planned))
        bar.update(done + k - bar.n)

    written(0)
    todo = [j for j in planned if j.path in missing][ranks.rank::ranks.world_size]
    try:
        if todo:
            collect(todo, written)
    finally:
        bar.close()
    barrier()  # every rank's shards are written
    on_main(lambda: write_index(data_dir, shards=[entry(job) for job in planned], fields={}, image_size=None,
                                provenance=provenance, complete=True))
    return data_dir


def run_shard_jobs(todo: Sequence[Any], collect: Callable[[Any], Any], workers: int, initializer: Callable[[], None],
                   done: Callable[[int], None], cleanup: Callable[[], None] | None = None) -> None:
    """Run ``collect`` on every job of ``todo`` (dataclasses with a ``threads`` field): in a pool of
    ``workers`` spawned processes (each set up by ``initializer``) when there are several, else here with
    this process's thread count (restored after, then ``cleanup``); ``done(k)`` once ``k`` jobs are done."""
    if workers > 1 and len(todo) > 1:
        with mp.get_context("spawn").Pool(min(workers, len(todo)), initializer=initializer) as pool:
            for k, _ in enumerate(pool.imap_unordered(collect, todo), 1):
                done(k)
        return
    threads = torch.get_num_threads()
    try:
        for k, job in enumerate(todo, 1):
            collect(dataclasses.replace(job, threads=threads))
            done(k)
    finally:
        torch.set_num_threads(threads)
        if cleanup is not None:
            cleanup()


__all__ = ["collect_round_shards", "existing_round", "mixing_rate", "run_shard_jobs", "save_collector", "weights_digest"]
