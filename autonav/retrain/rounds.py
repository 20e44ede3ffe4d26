"""DAgger's round machinery, one for every agent kind (the stage driver is
:func:`autonav.retrain.shared.run_dagger_stage`; each kind's module keeps only its rollout, its labels and
its shard format: :mod:`autonav.retrain.dagger`, :mod:`autonav.topological.dagger`).

- :func:`mixing_rate`: the expert's share of executed actions in round ``i``;
- :func:`weights_digest` and :func:`save_collector`: the digest that names the policy collecting a round,
  and the round's ``collector.pt`` written once and checked on resume;
- :func:`existing_round`: a round's index, refused when another policy or other settings collected it;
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

from autonav.data.collect import describe_difference
from autonav.data.shards import read_index
from autonav.errors import ConfigError
from autonav.retrain.agent import state_digest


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


__all__ = ["existing_round", "mixing_rate", "run_shard_jobs", "save_collector", "weights_digest"]
