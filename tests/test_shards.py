"""The generic shard store: write/read round trip, streaming order, resumable position, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from autonav.data.shards import FrameShards, ShardStream, write_index, write_shard
from autonav.errors import ConfigError

SHARD_SIZES = [7, 5, 9, 4]


def _make_store(root, sizes=SHARD_SIZES, complete=True):
    rng = np.random.default_rng(0)
    entries, offset, written = [], 0, {}
    for j, n in enumerate(sizes):
        arrays = {
            "rgb": rng.integers(0, 256, size=(n, 4, 5, 3), dtype=np.uint8),
            "depth": rng.random((n, 4, 5)).astype(np.float16),
            "frame_id": np.arange(offset, offset + n, dtype=np.int64),
            "episode_start": np.arange(n) % 3 == 0,
        }
        name = f"shard_{j:05d}.npz"
        assert write_shard(root / name, arrays) == n
        entries.append({"file": name, "frames": n, "stats": {"count": float(n)}})
        written[j] = arrays
        offset += n
    fields = {"rgb": {"dtype": "uint8", "shape": [4, 5, 3]}, "depth": {"dtype": "float16", "shape": [4, 5]},
              "frame_id": {"dtype": "int64", "shape": []}, "episode_start": {"dtype": "bool", "shape": []}}
    write_index(root, shards=entries, fields=fields, image_size=(4, 5), provenance={"note": "test"},
                complete=complete)
    return written


def test_round_trip_exact(tmp_path):
    written = _make_store(tmp_path)
    store = FrameShards(tmp_path)
    assert store.num_frames == sum(SHARD_SIZES) and store.num_shards == 4
    assert store.image_size == (4, 5) and store.provenance == {"note": "test"}
    assert store.stat_sum("count") == sum(SHARD_SIZES)
    index = json.loads((tmp_path / "index.json").read_text())
    assert index["total_frames"] == sum(SHARD_SIZES) and [s["frames"] for s in index["shards"]] == SHARD_SIZES
    for j, arrays in written.items():
        loaded = store.load_shard(j)
        for k, v in arrays.items():
            assert loaded[k].dtype == v.dtype
            np.testing.assert_array_equal(loaded[k], v)
    assert set(store.load_shard(1, ["depth"])) == {"depth"}


@pytest.mark.parametrize("batch_size,buffer", [(4, 1), (6, 2), (50, 4)])
def test_every_frame_once_per_epoch(tmp_path, batch_size, buffer):
    _make_store(tmp_path)
    store = FrameShards(tmp_path)
    stream = ShardStream(store, batch_size, seed=3, buffer_shards=buffer, epochs=2)
    seen = [b["frame_id"] for b in stream]
    ids = np.concatenate(seen)
    n = store.num_frames
    assert len(ids) == 2 * n
    for epoch in (ids[:n], ids[n:]):  # each epoch is a permutation of all frames
        np.testing.assert_array_equal(np.sort(epoch), np.arange(n))
    assert not np.array_equal(ids[:n], ids[n:])  # epochs are reshuffled
    assert all(len(b) == batch_size for b in seen[:-1])
    # the stream's own global index agrees with the stored one
    for b in ShardStream(store, batch_size, seed=3, buffer_shards=buffer, epochs=1):
        np.testing.assert_array_equal(b["index"], b["frame_id"])


def test_shuffle_stays_within_buffer(tmp_path):
    _make_store(tmp_path)
    store = FrameShards(tmp_path)
    stream = ShardStream(store, 1, seed=5, buffer_shards=1, epochs=1)
    shard_of = np.searchsorted(store.offsets, np.concatenate([b["index"] for b in stream]), side="right") - 1
    # with a one-shard buffer, each shard's frames come out contiguously
    changes = np.count_nonzero(np.diff(shard_of))
    assert changes == store.num_shards - 1


def test_unshuffled_is_storage_order(tmp_path):
    _make_store(tmp_path)
    store = FrameShards(tmp_path)
    ids = np.concatenate([b["frame_id"] for b in ShardStream(store, 4, seed=0, shuffle=False, epochs=1)])
    np.testing.assert_array_equal(ids, np.arange(store.num_frames))


def test_seeded_and_resumable(tmp_path):
    _make_store(tmp_path)
    store = FrameShards(tmp_path)
    full = ShardStream(store, 5, seed=11)
    expected = [full.next_batch()["frame_id"] for _ in range(12)]  # crosses epochs (25 frames/epoch)
    other = ShardStream(store, 5, seed=12)
    assert not all(np.array_equal(a, other.next_batch()["frame_id"]) for a in expected)
    first = ShardStream(store, 5, seed=11)
    got = [first.next_batch()["frame_id"] for _ in range(7)]
    state = first.state_dict()
    resumed = ShardStream(store, 5, seed=11)
    resumed.load_state_dict(state)
    got += [resumed.next_batch()["frame_id"] for _ in range(5)]
    for a, b in zip(expected, got):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ConfigError, match="seed"):
        ShardStream(store, 5, seed=99).load_state_dict(state)


def test_previous_frame_within_shard(tmp_path):
    _make_store(tmp_path)
    store = FrameShards(tmp_path)
    stream = ShardStream(store, 8, seed=1, epochs=1, previous=["frame_id"])
    for b in stream:
        local = b["index"] - store.offsets[np.searchsorted(store.offsets, b["index"], side="right") - 1]
        np.testing.assert_array_equal(b["has_prev"], local > 0)
        np.testing.assert_array_equal(b["prev_frame_id"], np.where(local > 0, b["frame_id"] - 1, b["frame_id"]))
        assert "prev_rgb" not in b


def test_errors(tmp_path):
    with pytest.raises(ConfigError, match="index not found"):
        FrameShards(tmp_path)
    _make_store(tmp_path, complete=False)
    with pytest.raises(ConfigError, match="incomplete"):
        FrameShards(tmp_path)
    store = FrameShards(tmp_path, allow_incomplete=True)
    with pytest.raises(ConfigError, match="no field"):
        store.load_shard(0, ["nope"])
    (tmp_path / "shard_00002.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="unreadable shard"):
        store.load_shard(2)
    with pytest.raises(ValueError, match="leading frame axis"):
        write_shard(tmp_path / "x.npz", {"a": np.zeros(3), "b": np.zeros(4)})
    with pytest.raises(ValueError, match="reserved"):
        write_shard(tmp_path / "x.npz", {"prev_a": np.zeros(3)})
