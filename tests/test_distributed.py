"""Data-parallel Stage 1 (redesign issue 14): 2 gloo ranks spawned here equal one process, rank 0 alone writes.

Each spawned rank gets torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT) and
joins through :func:`autonav.utils.distributed.init_distributed`, as under ``torchrun --nproc-per-node 2``.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from autonav.errors import ConfigError
from autonav.utils import distributed as D

WORLD = 2
ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")

pytestmark = pytest.mark.slow  # torchrun-style process groups: skipped by scripts/test.sh --fast


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _join(rank: int, port: int) -> D.DistContext:
    os.environ.update({"RANK": str(rank), "WORLD_SIZE": str(WORLD), "LOCAL_RANK": str(rank),
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    torch.set_num_threads(1)
    ctx = D.init_distributed(backend="gloo")
    assert ctx == D.DistContext(rank, WORLD, rank, "gloo") and D.context() == ctx
    return ctx


def _spawn(fn, *args) -> None:
    mp.start_processes(fn, args=args, nprocs=WORLD, join=True, start_method="spawn")


# -- workers (module level: spawn pickles them by name) ------------------------------------------------
def _reduce_worker(rank: int, port: int, out: str, store: str) -> None:
    from autonav.auxiliary.trainer import train_auxiliary
    from tests.test_auxiliary_train import TinySupernet, _config

    _join(rank, port)
    try:
        shared, none_everywhere, only_rank0 = (torch.nn.Parameter(torch.zeros(3)) for _ in range(3))
        shared.grad = torch.full((3,), float(rank + 1))  # 1 and 2: mean 1.5
        if rank == 0:
            only_rank0.grad = torch.full((3,), 4.0)  # rank 1 contributes zeros: mean 2
        D.all_reduce_gradients([shared, none_everywhere, only_rank0])
        result = {"shared": shared.grad.clone(), "none": none_everywhere.grad,
                  "only0": None if only_rank0.grad is None else only_rank0.grad.clone(),
                  "broadcast": D.broadcast_object({"rank": rank}), "main": D.is_main()}
        try:  # 7 pairs cannot be split over 2 ranks
            train_auxiliary(TinySupernet(), _config(batch_size=7), store, Path(out) / f"bad{rank}")
        except ConfigError as err:
            result["error"] = str(err)
        torch.save(result, Path(out) / f"reduce{rank}.pt")
    finally:
        D.destroy()


def _stage1_worker(rank: int, port: int, out: str, store: str, kwargs: dict) -> None:
    import autonav.auxiliary.trainer as trainer
    from tests.test_auxiliary_train import TinySupernet, _config

    _join(rank, port)
    try:
        paths: list[list[int]] = []
        sample = trainer.sample_path

        def recording(supernet, generator):
            paths.append(sample(supernet, generator))
            return paths[-1]

        trainer.sample_path = recording
        torch.manual_seed(0)
        model = TinySupernet()
        result = trainer.train_auxiliary(model, _config(**kwargs), store, Path(out) / f"rank{rank}", eval_data=store)
        gathered: list[list[list[int]] | None] = [None] * WORLD
        torch.distributed.all_gather_object(gathered, paths)
        torch.save({"model": model.state_dict(), "heads": result.heads.state_dict(), "paths": gathered,
                    "history": result.history, "evaluations": result.evaluations}, Path(out) / f"stage1_{rank}.pt")
    finally:
        D.destroy()


class _Stop(Exception):
    pass


def _resume_worker(rank: int, port: int, out: str, store: str, kwargs: dict, stop_at: int) -> None:
    from autonav.auxiliary.trainer import train_auxiliary
    from tests.test_auxiliary_train import TinySupernet, _config

    _join(rank, port)
    try:
        def stop(iteration, _values):
            if iteration == stop_at:
                raise _Stop

        torch.manual_seed(rank)  # fresh weights differ by rank: a resumed run must take them from the checkpoint
        model = TinySupernet()
        try:  # both ranks in one folder, as under torchrun; only rank 0 writes it, both read it back
            train_auxiliary(model, _config(**kwargs), store, Path(out) / "shared", resume=True, callback=stop)
        except _Stop:
            pass
        if stop_at > kwargs["iterations"]:
            torch.save(model.state_dict(), Path(out) / f"resumed{rank}.pt")
    finally:
        D.destroy()


# -- tests ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from tests.test_auxiliary_train import _make_store

    return _make_store(tmp_path_factory.mktemp("frames"))


def test_all_reduce_gradients_and_batch_check(store, tmp_path):
    _spawn(_reduce_worker, _free_port(), str(tmp_path), str(store.root))
    for rank in range(WORLD):
        r = torch.load(tmp_path / f"reduce{rank}.pt", weights_only=False)
        assert torch.equal(r["shared"], torch.full((3,), 1.5))
        assert r["none"] is None  # no rank had a grad: it stays None (Adam keeps skipping it)
        assert torch.equal(r["only0"], torch.full((3,), 2.0))
        assert r["broadcast"] == {"rank": 0} and r["main"] == (rank == 0)
        assert "\n" not in r["error"] and "auxiliary.batch_size = 7" in r["error"] and "world size 2" in r["error"]
        assert not (tmp_path / f"bad{rank}").exists()  # refused before anything was written


def test_two_ranks_equal_one_process(store, tmp_path):
    from autonav.auxiliary.trainer import train_auxiliary
    from tests.test_auxiliary_train import TinySupernet, _config

    # hflip / jitter draw from the generator; centring is per share (module docstring), so it is off here;
    # fp32, since bf16 autocast rounds a half batch differently from a whole one (differences ~1e-2)
    kwargs = dict(iterations=4, batch_size=8, checkpoint_every=2, log_every=1, hflip=True, color_jitter=0.2,
                  weight_decay=1e-4, center_prediction=False, precision="fp32", eval_every=2, eval_frames=16,
                  bn_calibration_batches=1, grid_frames=2)
    _spawn(_stage1_worker, _free_port(), str(tmp_path), str(store.root), kwargs)
    torch.manual_seed(0)
    single = TinySupernet()
    reference = train_auxiliary(single, _config(**kwargs), store, tmp_path / "single", eval_data=store)

    ranks = [torch.load(tmp_path / f"stage1_{rank}.pt", weights_only=True) for rank in range(WORLD)]
    # (b) the weights of 2 ranks at 4 pairs each are those of one process at 8, up to float rounding
    worst = 0.0
    for name, want in (("model", single.state_dict()), ("heads", reference.heads.state_dict())):
        for key, value in want.items():
            for r in ranks:
                worst = max(worst, float((r[name][key].float() - value.float()).abs().max()))
    print(f"largest parameter difference, 2 ranks vs 1 process after 4 steps: {worst:.3e}")
    assert worst < 1e-5
    for got, want in zip(ranks[0]["history"], reference.history):
        assert got.keys() == want.keys() and all(abs(got[k] - want[k]) < 1e-5 for k in want)
    # every rank evaluated (at steps 2 and 4) what the single process did
    for r in ranks:
        assert [e["iteration"] for e in r["evaluations"]] == [e["iteration"] for e in reference.evaluations] == [2, 4]
        for got, want in zip(r["evaluations"], reference.evaluations):
            assert got["arch"] == want["arch"]
            bad = {k: (got[k], want[k]) for k in want if isinstance(want[k], float) and not abs(got[k] - want[k]) < 1e-4}
            assert not bad, bad
    # (c) the SPOS path of every step agrees across ranks
    paths = ranks[0]["paths"]
    assert len(paths[0]) == 4 + 2  # 4 steps, and the one evaluated path drawn at each of 2 evaluations
    assert paths[0] == paths[1] == ranks[1]["paths"][0]
    # (d) only rank 0 wrote files
    files = sorted(p.name for p in (tmp_path / "rank0").iterdir())
    assert {"checkpoint.pt", "encoder.pt", "heads.pt", "tb", "eval"} <= set(files)
    assert (tmp_path / "rank0" / "eval" / "metrics.json").is_file()
    assert not (tmp_path / "rank1").exists()


def test_two_ranks_resume_from_rank0_checkpoint(store, tmp_path):
    from autonav.auxiliary.trainer import train_auxiliary
    from tests.test_auxiliary_train import TinySupernet, _config

    kwargs = dict(iterations=6, batch_size=8, checkpoint_every=3, log_every=1, hflip=True, color_jitter=0.2,
                  center_prediction=False, precision="fp32")
    _spawn(_resume_worker, _free_port(), str(tmp_path), str(store.root), kwargs, 5)  # killed after step 5
    assert torch.load(tmp_path / "shared" / "checkpoint.pt", weights_only=True)["iteration"] == 3
    _spawn(_resume_worker, _free_port(), str(tmp_path), str(store.root), kwargs, 99)  # resumed from step 3
    torch.manual_seed(0)
    single = TinySupernet()
    train_auxiliary(single, _config(**kwargs), store, tmp_path / "single")
    for rank in range(WORLD):
        got = torch.load(tmp_path / f"resumed{rank}.pt", weights_only=True)
        worst = max(float((got[k] - v).abs().max()) for k, v in single.state_dict().items())
        assert worst < 1e-5, (rank, worst)


def _local_bn_worker(rank: int, port: int, out: str, store: str, kwargs: dict) -> None:
    from autonav.auxiliary.trainer import train_auxiliary
    from tests.test_auxiliary_train import TinySupernet, _config

    _join(rank, port)
    try:
        torch.manual_seed(rank)
        model = TinySupernet()
        result = train_auxiliary(model, _config(**kwargs), store, Path(out) / "shared")
        torch.save({"model": model.state_dict(), "heads": result.heads.state_dict()}, Path(out) / f"local{rank}.pt")
    finally:
        D.destroy()


def test_per_rank_batch_norm_keeps_the_ranks_alike(store, tmp_path):
    """``global_batch_norm: false``: per-rank statistics (plain DDP), yet both ranks end with the same weights
    and rank 0's running statistics, and the result differs from the global-batch one only through them."""
    kwargs = dict(iterations=4, batch_size=8, checkpoint_every=2, log_every=1, center_prediction=False,
                  precision="fp32", global_batch_norm=False)
    _spawn(_local_bn_worker, _free_port(), str(tmp_path), str(store.root), kwargs)
    ranks = [torch.load(tmp_path / f"local{rank}.pt", weights_only=True) for rank in range(WORLD)]
    for name in ("model", "heads"):
        for key, value in ranks[0][name].items():
            assert torch.equal(value, ranks[1][name][key]), (name, key)
    assert any("running_mean" in key for key in ranks[0]["heads"])  # the heads hold BatchNorms


def test_without_torchrun_nothing_changes(monkeypatch):
    for name in ENV:
        monkeypatch.delenv(name, raising=False)
    assert D.init_distributed() == D.SINGLE == D.context()
    assert D.SINGLE.world_size == 1 and D.SINGLE.main and not D.SINGLE.distributed
    assert not torch.distributed.is_initialized()
    p = torch.nn.Parameter(torch.zeros(2))
    p.grad = torch.ones(2)
    D.all_reduce_gradients([p])
    D.barrier()
    assert torch.equal(p.grad, torch.ones(2)) and D.broadcast_object([1]) == [1] and D.is_main()
    assert list(D.shard_indices(8, 1, 2)) == [4, 5, 6, 7] and list(D.shard_indices(8, 0, 1)) == list(range(8))
    D.check_divisible("auxiliary.batch_size", 7, 1)  # a world of one takes any batch
    with pytest.raises(ConfigError, match="auxiliary.batch_size = 7 is not divisible by the world size 2"):
        D.check_divisible("auxiliary.batch_size", 7, 2)
