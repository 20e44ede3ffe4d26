"""Frame collection from the simulator into shards: content, reuse, resume by shard, worker independence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from autonav.auxiliary.collect import CollectionSettings, collect_frames
from autonav.data.shards import FrameShards
from autonav.errors import ConfigError

pytestmark = pytest.mark.slow  # frame collection: skipped by scripts/test.sh --fast
SETTINGS = CollectionSettings(shard_frames=16, expert_fraction=0.5, random_walk_steps=(4, 10), expert_max_steps=12)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("aux") / "train"
    path = collect_frames(out, "train", 2, 56, 32, workers=2, seed=3, settings=SETTINGS, progress=False)
    return path


def test_collected_content(collected):
    store = FrameShards(collected)
    assert store.num_frames == 56 and store.shard_frames == [16, 16, 16, 8]
    assert store.image_size == (32, 32)
    prov = store.provenance
    assert prov["split"] == "train" and prov["scenes"] == [0, 1] and prov["sim"]["far"] > 0
    assert {s["scene"] for s in store.index["shards"]} == {0, 1}
    experts = 0
    for j in range(store.num_shards):
        d = store.load_shard(j)
        assert d["rgb"].shape[1:] == (32, 32, 3) and d["rgb"].dtype == np.uint8
        assert d["depth"].shape[1:] == (32, 32) and d["normals"].shape[1:] == (32, 32, 3)
        assert d["episode_start"][0]  # every shard begins an episode
        np.testing.assert_array_equal(d["action"] == -1, d["episode_start"])
        assert set(np.unique(d["action"])) <= {-1, 0, 1, 2}
        # a new episode id exactly where episode_start is set
        np.testing.assert_array_equal(np.diff(d["episode"]) != 0, d["episode_start"][1:])
        depth = d["depth"].astype(np.float32)
        assert np.isfinite(depth).all() and depth.min() >= 0 and depth.max() <= prov["sim"]["far"]
        norms = np.linalg.norm(d["normals"].astype(np.float32), axis=-1)
        assert np.abs(norms[depth > 0] - 1).max() < 0.01
        # turning changes yaw by the configured angle and does not move the agent
        turn = np.flatnonzero(np.isin(d["action"], [1, 2]))
        dyaw = np.angle(np.exp(1j * (d["pose"][turn, 2] - d["pose"][turn - 1, 2])))
        expected = np.where(d["action"][turn] == 1, 1, -1) * np.radians(prov["sim"]["turn_degrees"])
        np.testing.assert_allclose(dyaw, expected, atol=1e-4)
        experts += int(d["expert"].any())
        stats = store.index["shards"][j]["stats"]
        assert stats["depth_count"] == float(((depth > 0) & (depth < prov["sim"]["far"])).sum())
    assert experts > 0  # the expert appears; random walks fill the rest


def test_reuse_and_resume_by_shard(collected, tmp_path):
    index_path = collected / "index.json"
    stamp = index_path.stat().st_mtime_ns
    again = collect_frames(collected, "train", 2, 56, 32, workers=2, seed=3, settings=SETTINGS, progress=False)
    assert again == collected and index_path.stat().st_mtime_ns == stamp  # nothing recollected

    # simulate an interrupted run: copy the store, lose one shard, mark the index incomplete
    partial = tmp_path / "partial"
    partial.mkdir()
    for f in collected.iterdir():
        (partial / f.name).write_bytes(f.read_bytes())
    (partial / "shard_00002.npz").unlink()
    index = json.loads(index_path.read_text())
    index["complete"] = False
    (partial / "index.json").write_text(json.dumps(index))
    kept = (partial / "shard_00001.npz").stat().st_mtime_ns
    collect_frames(partial, "train", 2, 56, 32, workers=1, seed=3, settings=SETTINGS, progress=False)
    assert (partial / "shard_00001.npz").stat().st_mtime_ns == kept  # finished shards are kept
    a, b = FrameShards(collected), FrameShards(partial)
    assert a.index["shards"] == b.index["shards"]
    # the regenerated shard (made in this process instead of a worker) is identical
    for k, v in a.load_shard(2).items():
        np.testing.assert_array_equal(v, b.load_shard(2)[k])


def test_mismatched_settings_are_refused(collected):
    with pytest.raises(ConfigError, match="other settings.*seed"):
        collect_frames(collected, "train", 2, 56, 32, workers=1, seed=4, settings=SETTINGS, progress=False)
    with pytest.raises(ConfigError, match="split"):
        collect_frames(collected, "nope", 2, 56, 32, workers=1, seed=3, settings=SETTINGS, progress=False)
