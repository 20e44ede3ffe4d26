"""Compressed frame shards with a small JSON index, streamed one buffer of shards at a time.

A *shard store* is a folder::

    index.json            format, completeness flag, per-frame field specs, image size, provenance,
                          and one entry per shard: file name, frame count, optional summary stats
    shard_00000.npz       np.savez_compressed of named arrays that share the leading (frame) axis
    ...

The store is generic: it knows nothing about what the arrays mean, so the same code holds auxiliary
frames (Stage 1) and demonstrations (Stage 2). Shards are written atomically (temp file + rename), so a
shard file that exists is whole; an index with ``"complete": false`` marks a collection that can be
resumed shard by shard.

:class:`ShardStream` reads it without holding more than ``buffer_shards`` shards in memory. Its sample
order is a pure function of ``(seed, position)`` -- epoch ``e`` permutes the shards, cuts them into groups
of ``buffer_shards`` and permutes the frames inside each group with generators seeded from
``(seed, e, group)`` -- so the stream's whole state is one integer, ``position`` (samples consumed), and a
resumed training run sees exactly the batches an uninterrupted one would have seen.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch.utils.data

from autonav.errors import ConfigError
from autonav.utils.files import atomic_write_bytes, atomic_write_json

INDEX_NAME = "index.json"
FORMAT = "autonav-shards/1"
RESERVED = ("index", "has_prev")  # keys ShardStream adds to every batch


def field_specs(arrays: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Per-frame dtype and shape of each array (the leading frame axis dropped), for the index."""
    return {k: {"dtype": str(v.dtype), "shape": list(v.shape[1:])} for k, v in arrays.items()}


def write_shard(path: str | Path, arrays: Mapping[str, np.ndarray]) -> int:
    """Write one compressed shard atomically and return its frame count.

    All arrays must share the leading (frame) axis; names must not clash with the keys the stream adds.
    """
    if not arrays:
        raise ValueError("write_shard: no arrays given")
    lengths = {k: int(v.shape[0]) if v.ndim else -1 for k, v in arrays.items()}
    if len(set(lengths.values())) != 1 or -1 in lengths.values():
        raise ValueError(f"write_shard: arrays must share the leading frame axis, got {lengths}")
    clash = [k for k in arrays if k in RESERVED or k.startswith("prev_")]
    if clash:
        raise ValueError(f"write_shard: field names {clash} are reserved (index, has_prev, prev_*)")
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{k: np.ascontiguousarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buffer.getvalue())
    return next(iter(lengths.values()))


def write_index(
    root: str | Path,
    *,
    shards: Sequence[Mapping[str, Any]],
    fields: Mapping[str, Mapping[str, Any]],
    image_size: Sequence[int] | None,
    provenance: Mapping[str, Any],
    complete: bool,
) -> Path:
    """Write ``root/index.json`` atomically; ``shards`` entries hold at least ``file`` and ``frames``."""
    for entry in shards:
        if "file" not in entry or "frames" not in entry:
            raise ValueError(f"write_index: shard entry {dict(entry)} needs 'file' and 'frames'")
    index = {
        "format": FORMAT,
        "complete": bool(complete),
        "total_frames": int(sum(int(s["frames"]) for s in shards)),
        "image_size": list(image_size) if image_size is not None else None,
        "fields": {k: dict(v) for k, v in fields.items()},
        "provenance": dict(provenance),
        "shards": [dict(s) for s in shards],
    }
    path = Path(root) / INDEX_NAME
    atomic_write_json(path, index)
    return path


def read_index(root: str | Path) -> dict[str, Any]:
    """Read and check ``index.json`` of a store (``root`` is the folder or the index file itself)."""
    path = Path(root)
    if path.is_dir() or path.name != INDEX_NAME:
        path = path / INDEX_NAME
    if not path.is_file():
        raise ConfigError(f"{path}: shard index not found (the data were deleted, or never collected): delete "
                          f"the run folder's stages after the one that collects {path.parent.name}, or choose a "
                          "fresh --out, and run again with --resume")
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not valid JSON (line {err.lineno})") from None
    if not isinstance(index, dict) or index.get("format") != FORMAT:
        raise ConfigError(f"{path}: not an autonav shard index (expected format {FORMAT!r})")
    for key in ("shards", "fields", "complete"):
        if key not in index:
            raise ConfigError(f"{path}: index has no {key!r} entry")
    return index


class FrameShards:
    """A read-only handle on a complete shard store: metadata up front, arrays one shard at a time."""

    def __init__(self, path: str | Path, *, allow_incomplete: bool = False) -> None:
        root = Path(path)
        self.root = root.parent if root.name == INDEX_NAME else root
        self.index = read_index(self.root)
        if not self.index["complete"] and not allow_incomplete:
            raise ConfigError(f"{self.root / INDEX_NAME}: collection is incomplete (rerun it to resume)")
        self.shard_frames: list[int] = [int(s["frames"]) for s in self.index["shards"]]
        self.offsets = np.concatenate([[0], np.cumsum(self.shard_frames)]).astype(np.int64)

    @property
    def num_frames(self) -> int:
        """Total number of frames over all shards."""
        return int(self.offsets[-1])

    @property
    def num_shards(self) -> int:
        return len(self.shard_frames)

    @property
    def fields(self) -> dict[str, dict[str, Any]]:
        """Per-frame ``{"dtype", "shape"}`` of every stored array."""
        return dict(self.index["fields"])

    @property
    def image_size(self) -> tuple[int, int] | None:
        size = self.index.get("image_size")
        return (int(size[0]), int(size[1])) if size else None

    @property
    def provenance(self) -> dict[str, Any]:
        """How the data was made (split, scenes, seed, simulator settings...)."""
        return dict(self.index.get("provenance", {}))

    def __len__(self) -> int:
        return self.num_frames

    def __repr__(self) -> str:
        return f"FrameShards({str(self.root)!r}, frames={self.num_frames}, shards={self.num_shards})"

    def stat_sum(self, name: str) -> float:
        """Sum over shards of the summary statistic ``name`` recorded at collection time."""
        total = 0.0
        for entry in self.index["shards"]:
            stats = entry.get("stats", {})
            if name not in stats:
                raise ConfigError(f"{self.root / INDEX_NAME}: shard {entry['file']} has no stat {name!r}")
            total += float(stats[name])
        return total

    def load_shard(self, i: int, fields: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Load the arrays of shard ``i`` (all fields, or only ``fields``), checking the frame count."""
        entry = self.index["shards"][i]
        path = self.root / entry["file"]
        names = list(fields) if fields is not None else list(self.index["fields"])
        unknown = [n for n in names if n not in self.index["fields"]]
        if unknown:
            raise ConfigError(f"{self.root / INDEX_NAME}: no field(s) {unknown} (known: {sorted(self.fields)})")
        try:
            with np.load(path, allow_pickle=False) as npz:
                out = {n: npz[n] for n in names}
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
            raise ConfigError(f"{path}: unreadable shard ({type(err).__name__}: {err})") from None
        for n, arr in out.items():
            if arr.shape[0] != entry["frames"]:
                raise ConfigError(f"{path}: field {n!r} has {arr.shape[0]} frames, index says {entry['frames']}")
        return out

    def stream(self, batch_size: int, seed: int, **kwargs: Any) -> ShardStream:
        """A :class:`ShardStream` over this store (see its docstring for the options)."""
        return ShardStream(self, batch_size, seed, **kwargs)


class _Group:
    """The frames of one buffer of shards, concatenated, with this epoch's order over them."""

    def __init__(self, key: tuple[int, int], arrays: dict[str, np.ndarray], local: np.ndarray,
                 global_index: np.ndarray, order: np.ndarray) -> None:
        self.key = key
        self.arrays = arrays
        self.local = local  # frame index inside its own shard
        self.global_index = global_index
        self.order = order


class ShardStream(torch.utils.data.IterableDataset):
    """Batches of frames from a :class:`FrameShards`, shuffled within a buffer of shards, seeded, resumable.

    Each batch is a ``dict`` of numpy arrays: the requested fields, ``index`` (global frame number) and,
    with ``previous``, ``prev_<field>`` (the frame before, in the same shard) and ``has_prev`` (False for a
    shard's first frame, whose ``prev_*`` is the frame itself). Every epoch yields every frame exactly once.

    ``epochs=None`` streams forever and every batch is full (batches run across epochs); otherwise the
    stream stops after ``epochs`` epochs and the last batch may be short. The state is ``position``; pass
    it back (``position=`` or :meth:`load_state_dict`) to continue where a run stopped. Iterate it in the
    main process (``DataLoader(stream, batch_size=None, num_workers=0)`` or plain ``iter``): the order is
    defined over one reader, and forked workers would each replay it.
    """

    def __init__(
        self,
        shards: FrameShards,
        batch_size: int,
        seed: int,
        *,
        buffer_shards: int = 4,
        shuffle: bool = True,
        epochs: int | None = None,
        fields: Sequence[str] | None = None,
        previous: bool | Sequence[str] = False,
        position: int = 0,
    ) -> None:
        super().__init__()
        if batch_size < 1:
            raise ConfigError(f"batch_size: expected >= 1, got {batch_size}")
        if buffer_shards < 1:
            raise ConfigError(f"buffer_shards: expected >= 1, got {buffer_shards}")
        if shards.num_frames == 0:
            raise ConfigError(f"{shards.root}: shard store holds no frames")
        self.shards = shards
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.buffer_shards = int(buffer_shards)
        self.shuffle = bool(shuffle)
        self.epochs = epochs
        self.fields = list(fields) if fields is not None else list(shards.fields)
        if previous is True:
            self.prev_fields = list(self.fields)
        elif previous is False:
            self.prev_fields = []
        else:
            self.prev_fields = list(previous)
        missing = [f for f in self.prev_fields if f not in self.fields]
        if missing:
            raise ConfigError(f"previous: fields {missing} are not among the streamed fields {self.fields}")
        self.position = int(position)
        self._plans: dict[int, list[list[int]]] = {}
        self._group: _Group | None = None

    # -- state -----------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, int]:
        """Everything needed to continue the stream: the seed (checked) and samples consumed."""
        return {"seed": self.seed, "position": self.position}

    def load_state_dict(self, state: Mapping[str, int]) -> None:
        if int(state["seed"]) != self.seed:
            raise ConfigError(f"stream seed {state['seed']} in the checkpoint differs from {self.seed}")
        self.position = int(state["position"])

    @property
    def epoch(self) -> int:
        """Epochs completed so far (fractional progress dropped)."""
        return self.position // self.shards.num_frames

    # -- order -----------------------------------------------------------------------------------------
    def _plan(self, epoch: int) -> list[list[int]]:
        """Shard ids of each buffer group in ``epoch`` (a pure function of seed and epoch)."""
        if epoch not in self._plans:
            n = self.shards.num_shards
            if self.shuffle:
                order = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, 0])).permutation(n)
            else:
                order = np.arange(n)
            step = self.buffer_shards
            self._plans = {epoch: [order[i:i + step].tolist() for i in range(0, n, step)]}
        return self._plans[epoch]

    def _locate(self, position: int) -> tuple[int, int, int]:
        """(epoch, group, offset inside the group's order) of sample number ``position``."""
        epoch, within = divmod(position, self.shards.num_frames)
        for g, shard_ids in enumerate(self._plan(epoch)):
            size = sum(self.shards.shard_frames[s] for s in shard_ids)
            if within < size:
                return epoch, g, within
            within -= size
        raise AssertionError("position beyond the epoch")  # unreachable: groups cover the epoch

    def _load_group(self, epoch: int, g: int) -> _Group:
        if self._group is not None and self._group.key == (epoch, g):
            return self._group
        self._group = None  # release the previous buffer before loading the next
        shard_ids = self._plan(epoch)[g]
        parts = [self.shards.load_shard(s, self.fields) for s in shard_ids]
        arrays = {f: np.concatenate([p[f] for p in parts]) for f in self.fields}
        local = np.concatenate([np.arange(self.shards.shard_frames[s]) for s in shard_ids])
        global_index = np.concatenate([self.shards.offsets[s] + np.arange(self.shards.shard_frames[s])
                                       for s in shard_ids]).astype(np.int64)
        size = len(local)
        if self.shuffle:
            order = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, g + 1])).permutation(size)
        else:
            order = np.arange(size)
        self._group = _Group((epoch, g), arrays, local, global_index, order)
        return self._group

    def _take(self, group: _Group, rows: np.ndarray) -> dict[str, np.ndarray]:
        out = {f: group.arrays[f][rows] for f in self.fields}
        out["index"] = group.global_index[rows]
        if self.prev_fields:
            has_prev = group.local[rows] > 0
            prev_rows = np.where(has_prev, rows - 1, rows)
            for f in self.prev_fields:
                out[f"prev_{f}"] = group.arrays[f][prev_rows]
            out["has_prev"] = has_prev
        return out

    # -- iteration -------------------------------------------------------------------------------------
    def _end(self) -> int | None:
        return None if self.epochs is None else self.epochs * self.shards.num_frames

    def next_batch(self) -> dict[str, np.ndarray] | None:
        """The next batch (advancing ``position``), or None once a finite stream is exhausted."""
        end = self._end()
        parts: list[dict[str, np.ndarray]] = []
        taken = 0
        while taken < self.batch_size:
            pos = self.position + taken
            if end is not None and pos >= end:
                break
            epoch, g, offset = self._locate(pos)
            group = self._load_group(epoch, g)
            k = min(self.batch_size - taken, len(group.order) - offset)
            if end is not None:
                k = min(k, end - pos)
            parts.append(self._take(group, group.order[offset:offset + k]))
            taken += k
        if not parts:
            return None
        self.position += taken
        if len(parts) == 1:
            return parts[0]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        info = torch.utils.data.get_worker_info()
        if info is not None and info.num_workers > 1:
            raise ConfigError("ShardStream: use num_workers=0 (the order is defined over one reader)")
        while True:
            batch = self.next_batch()
            if batch is None:
                return
            yield batch
