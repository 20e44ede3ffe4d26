"""Data-parallel Stage 2 (redesign issue 14): 2 gloo ranks spawned here search as one process does.

Each spawned rank gets torchrun's environment and joins through
:func:`autonav.utils.distributed.init_distributed`, as under ``torchrun --nproc-per-node 2``; the helpers
(``_free_port``, ``_join``, ``_spawn``) are those of ``tests/test_distributed.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from autonav.errors import ConfigError
from autonav.utils import distributed as D
from tests.test_distributed import WORLD, _free_port, _join, _spawn

pytestmark = pytest.mark.slow  # two-rank searches: skipped by scripts/test.sh --fast

LANES = 4  # the global batch: 2 lanes per rank
RUN = dict(iterations=6, warmup_iterations=2, lanes=LANES, checkpoint_every=3, log_every=2)
"""6 policy steps and 4 β steps (after a warm-up of 2), checkpoints at 3 and 6."""
INIT_SEED = 123
"""Rank 0 builds the supernet from this seed, rank r from INIT_SEED + r: rank 0's weights must reach the others."""


class _Writer:
    """A stand-in for TensorBoard's SummaryWriter that counts what it is given."""

    def __init__(self) -> None:
        self.scalars = 0

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.scalars += 1


def _build(out_dir: Path, init_seed: int, writer: Any = None, **overrides: Any):
    from autonav.policy.demos import split_demonstrations
    from autonav.search.bc_search import BCSearch
    from autonav.search_space import build_supernet
    from tests.test_search_bc import SIZE, small_config, synthetic_demos

    torch.manual_seed(init_seed)
    supernet = build_supernet("S", 4, 32, SIZE)
    train, val = split_demonstrations(synthetic_demos(12), 0.3, by_scene=False, seed=0)
    return BCSearch(supernet, train, val, small_config(**{**RUN, **overrides}), 0, out_dir, writer, progress=False)


def _record_paths(search) -> list[tuple[str, list[tuple[int, ...]]]]:
    """Every path the search draws from now on: ("policy", one op per layer) or ("arch", two per layer)."""
    drawn: list[tuple[str, list[tuple[int, ...]]]] = []
    for kind, strategy in (("policy", search.uniform), ("arch", search.two_path)):
        def sample(supernet, kind=kind, inner=strategy.sample):
            choices = inner(supernet)
            drawn.append((kind, [c.indices for c in choices]))
            return choices
        strategy.sample = sample
    return drawn


def _outcome(search, paths: list) -> dict[str, Any]:
    return {"beta": [b.detach().clone() for b in search.supernet.arch_parameters()],
            "policy": {k: v.clone() for k, v in search.policy.state_dict().items()},
            "supernet": {k: v.clone() for k, v in search.supernet.state_dict().items()},
            "hidden": [search.train_stream.hidden.clone(), search.val_stream.hidden.clone()],
            "paths": paths, "log": search.loop.history, "beta_history": search.history,
            "iteration": search.iteration}


# -- workers (module level: spawn pickles them by name) ------------------------------------------------
def _search_worker(rank: int, port: int, out: str) -> None:
    """A 2-rank search, each rank in its own folder (so what rank 1 writes would show), and a bad batch."""
    _join(rank, port)
    try:
        writer = _Writer()
        search = _build(Path(out) / f"rank{rank}", INIT_SEED + rank, writer)
        paths = _record_paths(search)
        search.run(resume=True)
        gathered: list[Any] = [None] * WORLD
        torch.distributed.all_gather_object(gathered, paths)
        result = _outcome(search, gathered) | {"scalars": writer.scalars}
        try:  # 3 lanes cannot be split over 2 ranks
            _build(Path(out) / f"bad{rank}", INIT_SEED, lanes=3)
        except ConfigError as err:
            result["error"] = str(err)
        torch.save(result, Path(out) / f"search{rank}.pt")
    finally:
        D.destroy()


def _resume_worker(rank: int, port: int, out: str, iterations: int) -> None:
    """Both ranks in one folder, as under torchrun: rank 0 writes its checkpoint, both resume from it."""
    _join(rank, port)
    try:
        search = _build(Path(out) / "shared", INIT_SEED + rank, iterations=iterations)
        search.run(resume=True)
        torch.save(_outcome(search, []), Path(out) / f"resumed{iterations}_{rank}.pt")
    finally:
        D.destroy()


# -- fixtures: one 2-rank run and its one-process reference, shared by the tests ---------------------------
@pytest.fixture(scope="module")
def single(tmp_path_factory) -> dict[str, Any]:
    """One process at 4 lanes: the reference."""
    search = _build(tmp_path_factory.mktemp("single"), INIT_SEED)
    paths = _record_paths(search)
    search.run(resume=True)
    return _outcome(search, paths)


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory) -> tuple[Path, list[dict[str, Any]]]:
    out = tmp_path_factory.mktemp("two_ranks")
    _spawn(_search_worker, _free_port(), str(out))
    return out, [torch.load(out / f"search{rank}.pt", weights_only=False) for rank in range(WORLD)]


def _largest_difference(got: dict[str, Any], want: dict[str, Any]) -> float:
    pairs = list(zip(got["beta"], want["beta"])) + [(got["policy"][k], v) for k, v in want["policy"].items()]
    return max(float((a.float() - b.float()).abs().max()) for a, b in pairs)


# -- tests ---------------------------------------------------------------------------------------------
def test_paths_agree_across_ranks(two_ranks, single) -> None:
    _, ranks = two_ranks
    paths = ranks[0]["paths"]
    kinds = [kind for kind, _ in paths[0]]
    assert kinds.count("policy") == 6 and kinds.count("arch") == 4  # every step of both kinds was recorded
    assert all(len(indices) == 2 for kind, layers in paths[0] if kind == "arch" for indices in layers)
    assert paths[0] == paths[1] == ranks[1]["paths"][0]  # rank 0's draws are rank 1's, step by step
    assert paths[0] == single["paths"]  # and those of one process with the same seed


def test_two_ranks_equal_one_process(two_ranks, single) -> None:
    _, ranks = two_ranks
    worst = max(_largest_difference(r, single) for r in ranks)
    print(f"largest β / policy difference, 2 ranks at 2 lanes vs 1 process at 4 lanes after 6 steps: {worst:.3e}")
    for r in ranks:
        for got, want in zip(r["beta"], single["beta"]):
            torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        for key, want in single["policy"].items():
            torch.testing.assert_close(r["policy"][key], want, rtol=1e-5, atol=1e-5)
        for got, want in zip(r["hidden"], single["hidden"]):  # every lane's carried state, on every rank
            torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        # the logged losses are full-batch means, as one process logs them
        assert [h.keys() for h in r["log"]] == [h.keys() for h in single["log"]]
        for got, want in zip(r["log"], single["log"]):
            assert all(abs(got[k] - want[k]) < 1e-5 for k in want), (got, want)
        assert r["iteration"] == single["iteration"] == 6


def test_only_rank0_writes_and_ranks_end_identical(two_ranks) -> None:
    out, (rank0, rank1) = two_ranks
    assert {"checkpoint.pt", "beta_history.json"} <= {p.name for p in (out / "rank0").iterdir()}
    assert torch.load(out / "rank0" / "checkpoint.pt", weights_only=True)["iteration"] == 6
    assert not (out / "rank1").exists()  # rank 1 wrote nothing, not even its folder
    assert rank0["scalars"] > 0 and rank1["scalars"] == 0  # TensorBoard on rank 0 only
    for a, b in zip(rank0["beta"], rank1["beta"]):
        assert torch.equal(a, b)
    for name in ("policy", "supernet"):  # rank 1 built ω_f from another seed: it got rank 0's
        assert all(torch.equal(rank0[name][k], rank1[name][k]) for k in rank0[name])
    assert rank0["beta_history"] == rank1["beta_history"] and rank0["log"] == rank1["log"]


def test_lanes_not_divisible_by_world_size_is_a_one_line_config_error(two_ranks) -> None:
    out, ranks = two_ranks
    for rank, r in enumerate(ranks):
        message = r["error"]
        assert "\n" not in message and "search.lanes = 3" in message and "world size 2" in message
        assert not (out / f"bad{rank}").exists()  # refused before anything was written


def test_two_ranks_resume_from_rank0_checkpoint(tmp_path, single) -> None:
    _spawn(_resume_worker, _free_port(), str(tmp_path), 3)  # stops at step 3 with a checkpoint
    assert torch.load(tmp_path / "shared" / "checkpoint.pt", weights_only=True)["iteration"] == 3
    _spawn(_resume_worker, _free_port(), str(tmp_path), 6)  # both ranks continue from rank 0's step 3
    assert torch.load(tmp_path / "shared" / "checkpoint.pt", weights_only=True)["iteration"] == 6
    ranks = [torch.load(tmp_path / f"resumed6_{rank}.pt", weights_only=False) for rank in range(WORLD)]
    for a, b in zip(ranks[0]["beta"], ranks[1]["beta"]):
        assert torch.equal(a, b)
    assert all(torch.equal(ranks[0]["policy"][k], ranks[1]["policy"][k]) for k in ranks[0]["policy"])
    for r in ranks:  # the interrupted 2-rank search ends where the uninterrupted one process does
        assert r["iteration"] == 6
        worst = _largest_difference(r, single)
        assert worst < 1e-5, worst
        assert [h["iteration"] for h in r["beta_history"]] == [h["iteration"] for h in single["beta_history"]]
