"""The one resumable shard writer (autonav.data.collect): resume after a kill, provenance refusal, the final
index, worker-count independence and the resume rule's other rows. The worker is a toy (seeded numpy), so
these tests need no simulator."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autonav.data.collect import ShardJob, collect_shards, shard_file
from autonav.data.shards import FrameShards
from autonav.errors import ConfigError

HERE = Path(__file__).resolve().parent
PROVENANCE = {"kind": "toy", "seed": 5, "settings": {"size": 4, "bands": ["easy", "hard"]}}
MADE: list[int] = []  # shards made in this process (the in-process path), in order


def make(job: ShardJob) -> dict[str, np.ndarray]:
    """A toy worker: shard ``j`` is a pure function of ``(seed, j)``."""
    MADE.append(job.shard)
    if job.work.get("kill_at") == job.shard:
        os.kill(os.getpid(), signal.SIGKILL)  # the collecting process dies mid-run, as under `kill -9`
    if job.work.get("fail_at") == job.shard:
        raise RuntimeError("worker failed")
    rng = np.random.default_rng([job.work["seed"], job.shard])
    n = job.frames if job.frames is not None else 3 + job.shard
    return {"x": rng.normal(size=(n, job.work["size"])).astype(np.float32),
            "label": rng.integers(0, 4, size=n).astype(np.int64)}


def make_two(job: ShardJob) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A worker of two-file shards: a side table, then the frame file."""
    frames = make(job)
    return {"total": frames["x"].sum(axis=1)[:1]}, frames


def make_threads(job: ShardJob) -> dict[str, np.ndarray]:
    """A worker that records the torch thread count and SIGINT handler of the process that made the shard."""
    import torch

    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    return {"threads": np.full(2, torch.get_num_threads()), "ignores_sigint": np.full(2, ignored)}


def summarise(job: ShardJob, files) -> dict:
    return {"scene": job.shard % 2, "stats": {"label_sum": float(files[-1]["label"].sum())}}


def jobs(num: int = 5, frames: int | None = 6, **work) -> list[ShardJob]:
    return [ShardJob(j, (shard_file(j),), {"seed": 5, "size": 4, **work}, frames) for j in range(num)]


def arrays(root: Path) -> dict[str, np.ndarray]:
    out = {}
    for f in sorted(root.glob("*.npz")):
        with np.load(f) as npz:
            out.update({f"{f.name}/{k}": npz[k] for k in npz.files})
    return out


def assert_same(a: Path, b: Path) -> None:
    x, y = arrays(a), arrays(b)
    assert x.keys() == y.keys()
    for k in x:
        np.testing.assert_array_equal(x[k], y[k], err_msg=k)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> FrameShards:
    return collect_shards(tmp_path_factory.mktemp("ref") / "store", jobs(), PROVENANCE, make, summarise=summarise,
                          image_size=(2, 2))


def test_final_index_lists_every_shard(reference: FrameShards) -> None:
    index = json.loads((reference.root / "index.json").read_text())
    assert index["complete"] and index["provenance"] == PROVENANCE and index["image_size"] == [2, 2]
    assert [s["file"] for s in index["shards"]] == [f"shard_{j:05d}.npz" for j in range(5)]
    assert [list(s) for s in index["shards"]] == [["file", "frames", "scene", "stats"]] * 5  # file, frames first
    assert [s["frames"] for s in index["shards"]] == [6] * 5 and index["total_frames"] == 30
    assert [s["scene"] for s in index["shards"]] == [0, 1, 0, 1, 0]
    assert index["fields"] == {"x": {"dtype": "float32", "shape": [4]}, "label": {"dtype": "int64", "shape": []}}
    for j, entry in enumerate(index["shards"]):
        assert entry["stats"]["label_sum"] == float(reference.load_shard(j)["label"].sum())


def test_resume_after_a_kill_collects_only_the_missing_shards(reference: FrameShards, tmp_path: Path) -> None:
    store = tmp_path / "store"
    script = ("import sys; sys.path.insert(0, sys.argv[1]); import test_data_collect as t; "
              "t.collect_shards(sys.argv[2], t.jobs(kill_at=3), t.PROVENANCE, t.make, summarise=t.summarise, "
              "image_size=(2, 2))")
    done = subprocess.run([sys.executable, "-c", script, str(HERE), str(store)], capture_output=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == -signal.SIGKILL, done.stderr.decode()[-2000:]
    assert not json.loads((store / "index.json").read_text())["complete"]
    assert sorted(p.name for p in store.glob("shard_*.npz")) == [shard_file(j) for j in range(3)]
    kept = {j: (store / shard_file(j)).stat().st_mtime_ns for j in range(3)}

    with pytest.raises(ConfigError, match="interrupted collection; pass resume=True"):
        collect_shards(store, jobs(), PROVENANCE, make, summarise=summarise, image_size=(2, 2))
    MADE.clear()
    resumed = collect_shards(store, jobs(), PROVENANCE, make, summarise=summarise, image_size=(2, 2), resume=True)
    assert MADE == [3, 4]  # only the missing shards were made
    assert {j: (store / shard_file(j)).stat().st_mtime_ns for j in range(3)} == kept
    assert resumed.index == reference.index
    assert_same(store, reference.root)


def test_a_failed_worker_leaves_a_store_that_resumes(reference: FrameShards, tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="worker failed"):
        collect_shards(tmp_path, jobs(fail_at=1), PROVENANCE, make, summarise=summarise, image_size=(2, 2))
    MADE.clear()
    collect_shards(tmp_path, jobs(), PROVENANCE, make, summarise=summarise, image_size=(2, 2), resume=True)
    assert MADE == [1, 2, 3, 4]
    assert_same(tmp_path, reference.root)


def test_other_provenance_is_a_one_line_error_naming_the_key(reference: FrameShards) -> None:
    for changed, key in [({**PROVENANCE, "seed": 6}, "seed"),
                         ({**PROVENANCE, "settings": {"size": 5, "bands": ["easy", "hard"]}}, "settings.size"),
                         ({**PROVENANCE, "settings": {"size": 4, "bands": ["easy", "x"]}}, r"settings.bands\[1\]"),
                         ({**PROVENANCE, "extra": 1}, "extra")]:
        for resume in (False, True):
            with pytest.raises(ConfigError, match=f"other settings \\({key}: ") as info:
                collect_shards(reference.root, jobs(), changed, make, resume=resume)
            message = str(info.value)
            assert "\n" not in message and message.startswith(f"{reference.root}: ")
    assert FrameShards(reference.root).provenance == PROVENANCE  # nothing was overwritten


@pytest.mark.slow
def test_one_and_two_workers_give_the_same_files(reference: FrameShards, tmp_path: Path) -> None:
    two = collect_shards(tmp_path / "two", jobs(), PROVENANCE, make, summarise=summarise, image_size=(2, 2),
                         workers=2)
    assert two.index == reference.index
    assert_same(two.root, reference.root)


def test_a_complete_store_is_reused_whatever_resume_says(reference: FrameShards) -> None:
    stamp = (reference.root / "index.json").stat().st_mtime_ns
    planned: list[int] = []

    def plan() -> list[ShardJob]:
        planned.append(1)
        return jobs()

    MADE.clear()
    for resume in (False, True):
        again = collect_shards(reference.root, plan, PROVENANCE, make, summarise=summarise, resume=resume)
        assert again.index == reference.index
    assert MADE == [] and planned == []  # nothing made, and a deferred plan is not even built
    assert (reference.root / "index.json").stat().st_mtime_ns == stamp


def test_two_file_shards_write_the_side_file_first_and_resume(tmp_path: Path) -> None:
    def two_files(num: int = 3) -> list[ShardJob]:
        return [ShardJob(j, (shard_file(j, "side"), shard_file(j)), {"seed": 1, "size": 2}) for j in range(num)]

    def side(job: ShardJob, files) -> dict:
        return {"side_file": job.files[0], "rows": int(files[0]["total"].shape[0])}

    first = collect_shards(tmp_path / "a", two_files(), PROVENANCE, make_two, summarise=side)
    assert [s["frames"] for s in first.index["shards"]] == [3, 4, 5]  # counts known only once collected
    assert first.index["shards"][1] == {"file": "shard_00001.npz", "frames": 4, "side_file": "side_00001.npz",
                                        "rows": 1}
    # Interrupted after shard 1's side file but before its frame file: shard 1 is made again, whole.
    partial = tmp_path / "b"
    partial.mkdir()
    for name in ("index.json", "side_00000.npz", "shard_00000.npz", "side_00001.npz"):
        (partial / name).write_bytes((first.root / name).read_bytes())
    index = json.loads((partial / "index.json").read_text())
    (partial / "index.json").write_text(json.dumps({**index, "complete": False}))
    MADE.clear()
    again = collect_shards(partial, two_files(), PROVENANCE, make_two, summarise=side, resume=True)
    assert MADE == [1, 2] and again.index == first.index
    assert_same(partial, first.root)


def test_progress_counts_frames_or_shards(tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    collect_shards(tmp_path / "f", jobs(3), PROVENANCE, make, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(0, 18), (6, 18), (12, 18), (18, 18)]
    seen.clear()
    collect_shards(tmp_path / "s", jobs(3, frames=None), PROVENANCE, make, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(0, 3), (1, 3), (2, 3), (3, 3)]


def test_refusals_name_the_folder_or_file(reference: FrameShards, tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="folder is not empty and holds no shard store"):
        collect_shards(tmp_path, jobs(), PROVENANCE, make)
    # A leftover temp file of a killed index write does not count as content.
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / ".index.json.abc.tmp").write_text("{")
    collect_shards(fresh, jobs(2), PROVENANCE, make)
    # A kept shard that cannot be read, or holds other than the planned frames, is refused by name.
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in reference.root.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    index = json.loads((broken / "index.json").read_text())
    (broken / "index.json").write_text(json.dumps({**index, "complete": False}))
    (broken / "shard_00002.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="shard_00002.npz: unreadable shard file"):
        collect_shards(broken, jobs(), PROVENANCE, make, summarise=summarise, resume=True)
    with pytest.raises(ConfigError, match="shard_00001.npz: holds 6 frames, the plan says 7"):
        collect_shards(broken, [*jobs(1), ShardJob(1, (shard_file(1),), {"seed": 5, "size": 4}, 7)], PROVENANCE,
                       make, resume=True)


@pytest.mark.slow
def test_pool_workers_run_one_thread_and_leave_ctrl_c_to_the_parent(tmp_path: Path) -> None:
    store = collect_shards(tmp_path, [ShardJob(j, (shard_file(j),)) for j in range(3)], PROVENANCE, make_threads,
                           workers=2)
    for j in range(3):
        shard = store.load_shard(j)
        assert shard["threads"].tolist() == [1, 1] and shard["ignores_sigint"].all()
