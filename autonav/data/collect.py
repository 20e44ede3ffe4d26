"""The one resumable shard writer: every collector's plan -> worker pool -> index (redesign issue 13, item 3).

A collector hands :func:`collect_shards` only what is its own:

* its **plan**: the provenance record (everything that decides the data; never the worker count) and the
  list of :class:`ShardJob` -- shard number, the file names the shard writes, its planned frame count when
  known in advance, and ``work``, the collector's own picklable input for the shard. The list may be given
  as a function that builds it, called only when something is to be collected (a plan that samples
  episodes costs nothing when a complete store is reused);
* its **worker** ``make(job)``: a module-level function (it is pickled into spawned processes) returning the
  shard's arrays, one mapping per file of ``job.files`` (a bare mapping when there is one file). It must
  depend on the job alone, so a shard is the same whichever process made it and whenever;
* optional **hooks**: ``summarise(job, arrays)`` returns the collector's extra index-entry keys for a shard
  (its scene, summary stats, a second file's name...), called on the fresh arrays in the worker and on the
  arrays read back for a shard kept from an earlier run; ``cleanup()`` releases per-process caches (the
  worker simulator) after an in-process collection.

The writer owns the rest: the provenance check against an existing index (:func:`existing_store`), the
index written with ``complete: false`` before the first shard, skipping shards whose files exist, the
spawned worker pool (``workers > 1``; one torch thread each via
:func:`autonav.utils.threads.configure_worker`, Ctrl-C left to the parent via
:func:`autonav.utils.workers.ignore_sigint`) or in-process collection (``workers <= 1``), progress (a tqdm
bar or a ``progress(done, total)`` callback) and the final index: ``complete: true``, one entry per shard
in shard order (``file``, ``frames``, then the summary's keys) and the field specs every shard shares.
A shard's files are written atomically in ``job.files`` order, the last one (the frame file the index names)
last, so the existence of that file means the whole shard is on disk.

**The resume rule**, the same for every collector:

======================================== =================================================================
``root`` holds                           :func:`collect_shards`
======================================== =================================================================
nothing, or does not exist               collects every shard
a store made with other provenance       raises a one-line :class:`ConfigError` naming ``root`` and the first
                                         differing key, whatever ``resume`` says: a store is never
                                         overwritten or mixed with other data
a complete store, same provenance        reuses it: collects nothing and rewrites nothing
a partial store, same provenance         ``resume=True``: keeps every shard whose frame file exists and
                                         collects the missing ones; ``resume=False``: a ConfigError asking
                                         for ``resume=True`` (an interrupted run is never silently resumed)
files but no ``index.json``              a ConfigError: not a shard store (use another folder)
======================================== =================================================================

A kept shard is read back to rebuild its index entry; one that cannot be read, or whose frame count is not
the planned one, is a ConfigError naming the file (it is never silently regenerated: delete it and rerun).
Because shard ``j`` depends only on its job, a resumed store holds exactly the arrays of an uninterrupted
one, and 1 or N workers give the same files' arrays.

Users: :func:`autonav.auxiliary.collect.collect_frames`, :func:`autonav.policy.demos.collect_demonstrations`
(both ``resume=True`` by default: their callers pass no flag and always continued an interrupted store),
:func:`autonav.topological.pairs.collect_triplets` and :func:`autonav.topological.demos.collect_multigoal_demos`
(``resume=False`` by default; the stages pass ``resume=True``). The DAgger rounds keep their own loops (a
round's shards hold per-episode tables or torch checkpoints, and the batched layout fills several shards at
once) but refuse other provenance with the same comparison, :func:`describe_difference`.
"""

from __future__ import annotations

import multiprocessing as mp
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

import numpy as np
from tqdm import tqdm

from autonav.config import first_difference
from autonav.data.shards import INDEX_NAME, FrameShards, field_specs, read_index, write_index, write_shard
from autonav.errors import ConfigError
from autonav.utils.json_data import json_plain
from autonav.utils.workers import ignore_sigint

Arrays = Mapping[str, np.ndarray]
Made = Union[Arrays, Sequence[Arrays]]
"""What a worker returns: the arrays of each file of ``job.files`` (a bare mapping for a single file)."""


@dataclass(frozen=True)
class ShardJob:
    """One shard of a plan: its number, the files it writes and the collector's input for it."""

    shard: int
    """Position in the store, 0-based; the plan's jobs are numbered 0, 1, ... in order."""
    files: tuple[str, ...]
    """File names inside the store, written in this order; the last is the frame file the index names."""
    work: Any = None
    """The collector's own picklable input (scene, seeds, settings...)."""
    frames: int | None = None
    """Frames the shard will hold, when known in advance (checked; progress then counts frames)."""

    @property
    def file(self) -> str:
        """The shard's frame file (the one the index entry names; its existence marks the shard done)."""
        return self.files[-1]


def shard_file(j: int, stem: str = "shard", suffix: str = ".npz") -> str:
    """``shard_00003.npz``: the file name of shard ``j`` (``stem`` for a shard's other files, e.g. ``goals``)."""
    return f"{stem}_{j:05d}{suffix}"


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe_difference(saved: Mapping[str, Any], current: Mapping[str, Any]) -> str | None:
    """``seed: 3 there, 4 now``: the first differing dotted key of two provenance records (None if equal).

    The one comparison of every store's provenance (:func:`autonav.config.first_difference`, after both
    records are made plain JSON, as the index reads back); long values are cut to keep the line short.
    """
    found = first_difference(json_plain(saved), json_plain(current))
    if found is None:
        return None
    key, old, new = found
    return f"{key}: {_short(old)} there, {_short(new)} now"


def provenance_mismatch(root: str | Path, saved: Mapping[str, Any], current: Mapping[str, Any]) -> str | None:
    """The one-line refusal when ``saved`` (the store's provenance) differs from ``current``; None if equal.

    ``{root}: holds data made with other settings (seed: 3 there, 4 now); use another folder or delete this one``.
    """
    changed = describe_difference(saved, current)
    if changed is None:
        return None
    return f"{root}: holds data made with other settings ({changed}); use another folder or delete this one"


def _is_leftover(path: Path) -> bool:
    """A temporary file of an atomic write killed before its rename (``.index.json.xxxx.tmp``)."""
    return path.name.startswith(".") and path.name.endswith(".tmp")


def existing_store(root: str | Path, provenance: Mapping[str, Any]) -> dict[str, Any] | None:
    """The index of the store in ``root`` made with ``provenance``, or None when ``root`` holds nothing.

    Raises :class:`ConfigError` (one line) when the store was made with other provenance, or when ``root``
    holds files but no index (not a shard store).
    """
    root = Path(root)
    if not (root / INDEX_NAME).is_file():
        if root.is_dir() and any(not _is_leftover(p) for p in root.iterdir()):
            raise ConfigError(f"{root}: folder is not empty and holds no shard store ({INDEX_NAME}); "
                              "use another folder")
        return None
    index = read_index(root)
    refusal = provenance_mismatch(root, index.get("provenance", {}), provenance)
    if refusal is not None:
        raise ConfigError(refusal)
    return index


# ------------------------------------------------------------------------------------------------ one shard
def _as_files(job: ShardJob, made: Made) -> tuple[Arrays, ...]:
    arrays = (made,) if isinstance(made, Mapping) else tuple(made)
    if len(arrays) != len(job.files):
        raise ValueError(f"shard {job.shard}: the worker returned {len(arrays)} array sets for files {job.files}")
    return arrays


def _entry(root: Path, job: ShardJob, arrays: Sequence[Arrays],
           summarise: Callable[[ShardJob, Sequence[Arrays]], Mapping[str, Any]] | None,
           ) -> tuple[dict[str, Any], dict[str, Any]]:
    """(index entry, field specs) of a shard from its arrays."""
    main = arrays[-1]
    frames = int(next(iter(main.values())).shape[0])
    if job.frames is not None and frames != job.frames:
        raise ConfigError(f"{root / job.file}: holds {frames} frames, the plan says {job.frames} "
                          "(delete it and rerun)")
    entry = {"file": job.file, "frames": frames, **(dict(summarise(job, arrays)) if summarise else {})}
    return entry, field_specs(main)


def _collect_one(task: tuple[Callable[[ShardJob], Made], Any, ShardJob, str]) -> tuple[int, dict, dict]:
    """Make one shard, write its files in order (the frame file last) and return (shard, entry, fields)."""
    make, summarise, job, root = task
    arrays = _as_files(job, make(job))
    for name, part in zip(job.files, arrays):
        write_shard(Path(root) / name, part)
    entry, fields = _entry(Path(root), job, arrays, summarise)
    return job.shard, entry, fields


_WORKER_READY = False


def _collect_in_worker(task: tuple[Callable[[ShardJob], Made], Any, ShardJob, str]) -> tuple[int, dict, dict]:
    """:func:`_collect_one` in a pool worker: the process first gets one torch thread."""
    global _WORKER_READY
    if not _WORKER_READY:
        from autonav.utils.threads import configure_worker

        configure_worker()
        _WORKER_READY = True
    return _collect_one(task)


def _read_kept(root: Path, job: ShardJob) -> tuple[Arrays, ...]:
    """The arrays of a shard an earlier run wrote (ConfigError naming the file if it cannot be read)."""
    out = []
    for name in job.files:
        path = root / name
        try:
            with np.load(path, allow_pickle=False) as npz:
                out.append({k: npz[k] for k in npz.files})
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
            raise ConfigError(f"{path}: unreadable shard file of an earlier run ({type(err).__name__}); "
                              "delete it and rerun") from None
    return tuple(out)


def _checked_plan(jobs: list[ShardJob]) -> list[ShardJob]:
    """``jobs``, refused (ValueError) unless numbered 0, 1, ... with file names of their own."""
    if not jobs:
        raise ValueError("collect_shards: the plan has no shards")
    if [job.shard for job in jobs] != list(range(len(jobs))):
        raise ValueError("collect_shards: jobs must be numbered 0, 1, ... in order")
    names = [name for job in jobs for name in job.files]
    if not all(job.files for job in jobs) or len(set(names)) != len(names) or INDEX_NAME in names:
        raise ValueError("collect_shards: every job needs its own file names (and none may be the index)")
    return jobs


def _made_shards(root: Path, todo: Sequence[ShardJob], make: Callable[[ShardJob], Made],
                 summarise: Callable[[ShardJob, Sequence[Arrays]], Mapping[str, Any]] | None, workers: int,
                 cleanup: Callable[[], None] | None) -> Iterator[tuple[int, dict, dict]]:
    """``(shard, entry, fields)`` of each job of ``todo`` as it is written: in ``workers`` spawned processes
    when there are several jobs, else in this process (then ``cleanup``)."""
    if workers > 1 and len(todo) > 1:
        ctx = mp.get_context("spawn")  # no fork after torch / PyBullet state exists in the parent
        tasks = [(make, summarise, job, str(root)) for job in todo]
        with ctx.Pool(min(workers, len(todo)), initializer=ignore_sigint) as pool:
            yield from pool.imap_unordered(_collect_in_worker, tasks)
    elif todo:
        try:
            for job in todo:
                yield _collect_one((make, summarise, job, str(root)))
        finally:
            if cleanup is not None:
                cleanup()


class _Progress:
    """A collection's progress, in frames when every job plans its frame count (else in shards): a tqdm bar
    (``progress=True``) or ``progress(done, total)`` at the start and after each shard."""

    def __init__(self, jobs: Sequence[ShardJob], todo: Sequence[ShardJob], progress: bool | Callable[[int, int], None],
                 desc: str, unit: str) -> None:
        by_frames = all(job.frames is not None for job in jobs)
        self.by_frames = by_frames
        self.total = sum(self.size(job) for job in jobs)
        self.done = self.total - sum(self.size(job) for job in todo)
        self.bar = tqdm(total=self.total, initial=self.done, unit=unit if by_frames else "shard", desc=desc,
                        disable=progress is not True, dynamic_ncols=True)
        self.report = progress if callable(progress) else None
        if self.report:
            self.report(self.done, self.total)

    def size(self, job: ShardJob) -> int:
        return int(job.frames) if self.by_frames else 1

    def add(self, job: ShardJob) -> None:
        self.done += self.size(job)
        self.bar.update(self.size(job))
        if self.report:
            self.report(self.done, self.total)

    def close(self) -> None:
        self.bar.close()


# ------------------------------------------------------------------------------------------------ the store
def collect_shards(
    root: str | Path,
    jobs: Sequence[ShardJob] | Callable[[], Sequence[ShardJob]],
    provenance: Mapping[str, Any],
    make: Callable[[ShardJob], Made],
    *,
    summarise: Callable[[ShardJob, Sequence[Arrays]], Mapping[str, Any]] | None = None,
    cleanup: Callable[[], None] | None = None,
    image_size: Sequence[int] | None = None,
    workers: int = 0,
    resume: bool = False,
    progress: bool | Callable[[int, int], None] = False,
    desc: str = "collect",
    unit: str = "frame",
) -> FrameShards:
    """Collect the shards of ``jobs`` (or of ``jobs()``) into the store ``root`` by the module's resume rule.

    ``make`` and ``summarise`` must be module-level functions (pickled into spawned workers when
    ``workers > 1``; a script calling this then needs the ``if __name__ == "__main__":`` guard).
    ``image_size`` is recorded in the index. ``progress``: True shows a tqdm bar (``desc``), a callable gets
    ``(done, total)`` at the start and after each shard; both count frames (``unit``) when every job plans
    its frame count, else shards. Returns the complete store, opened.
    """
    root = Path(root)
    provenance = json_plain(provenance)
    index = existing_store(root, provenance)
    if index is not None and index["complete"]:
        missing = [s["file"] for s in index["shards"] if not (root / s["file"]).is_file()]
        if missing:
            raise ConfigError(f"{root / missing[0]}: listed in the complete index but missing "
                              "(delete the store and collect again)")
        return FrameShards(root)
    if index is not None and not resume:
        raise ConfigError(f"{root}: holds an interrupted collection; pass resume=True to continue it "
                          "or delete the folder")
    jobs = _checked_plan(list(jobs() if callable(jobs) else jobs))
    root.mkdir(parents=True, exist_ok=True)
    # The incomplete index first: a resumed (or mistaken) collection is checked against its provenance.
    write_index(root, shards=[], fields={}, image_size=image_size, provenance=provenance, complete=False)

    results: list[tuple[dict[str, Any], dict[str, Any]] | None] = [None] * len(jobs)
    for job in jobs:
        if (root / job.file).is_file():
            results[job.shard] = _entry(root, job, _read_kept(root, job), summarise)
    todo = [job for job in jobs if results[job.shard] is None]
    tracker = _Progress(jobs, todo, progress, desc, unit)
    try:
        for shard, entry, fields in _made_shards(root, todo, make, summarise, workers, cleanup):
            results[shard] = (entry, fields)
            tracker.add(jobs[shard])
    finally:
        tracker.close()

    entries = [r for r in results if r is not None]
    fields = entries[0][1]
    for entry, specs in entries:
        if specs != fields:
            raise ConfigError(f"{root / entry['file']}: fields differ from the other shards (delete it and rerun)")
    write_index(root, shards=[e for e, _ in entries], fields=fields, image_size=image_size, provenance=provenance,
                complete=True)
    return FrameShards(root)


__all__ = ["ShardJob", "collect_shards", "describe_difference", "existing_store", "provenance_mismatch",
           "shard_file"]
