"""Data-parallel BC (redesign issue 14): 2 gloo ranks at half the lanes train the weights of one process at
all of them, only rank 0 writes, a 2-rank run resumes from rank 0's checkpoint, and a lane count the world
size does not divide is a one-line error. Ranks are spawned here with torchrun's environment, as in
tests/test_distributed.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from autonav.errors import ConfigError
from autonav.policy import Demonstration
from autonav.policy.demos import DemoSet
from autonav.retrain import BCTrainer, RetrainBCConfig
from tests.test_distributed import WORLD, _free_port, _join, _spawn
from autonav.utils import distributed as D

CONFIG = dict(iterations=8, chunk_len=4, lanes=4, checkpoint_every=3, log_every=1, prev_action_dropout=0.2,
              inflection_weighting=True, blocked_weight=2.0)

pytestmark = pytest.mark.slow  # two ranks train: skipped by scripts/test.sh --fast


def _demos() -> DemoSet:
    rng = np.random.default_rng(0)
    demos = []
    for length in (7, 12, 5, 9, 3, 10, 6):  # uneven lengths: padded lanes, so shares hold unequal valid steps
        actions = rng.integers(0, 3, length)
        label = rng.random((length, 3)).astype(np.float32)
        demos.append(Demonstration(observation=rng.normal(size=(length, 6)).astype(np.float32),
                                   goal=rng.normal(size=(length, 2)).astype(np.float32), action=actions,
                                   label=label / label.sum(1, keepdims=True)))
    return DemoSet(demos, np.zeros(len(demos), dtype=np.int64))


def _train(out: Path, seed: int = 1, stop_at: int | None = None, **change: object) -> BCTrainer:
    from autonav.retrain.agent import new_policy

    trainer = BCTrainer(new_policy(6, 8, seed=seed), _demos(), RetrainBCConfig(**{**CONFIG, **change}), 1, out,
                        progress=False)
    if stop_at is not None:
        step = trainer.step

        def dying_step() -> tuple[float, float]:
            if trainer.iteration == stop_at:
                raise KeyboardInterrupt
            return step()

        trainer.step = dying_step  # type: ignore[method-assign]
    try:
        trainer.run(resume=True)
    except KeyboardInterrupt:
        pass
    return trainer


def _bc_worker(rank: int, port: int, out: str) -> None:
    _join(rank, port)
    try:
        result: dict[str, object] = {}
        trainer = _train(Path(out) / "shared", seed=1 + rank)  # rank 1's own init is replaced by rank 0's
        result["policy"] = trainer.policy.state_dict()
        result["hidden"] = trainer.stream.hidden.clone()
        result["loss"] = trainer.loop.last.get("loss")
        # resume: stopped during update 6 (after the checkpoint at 3), then continued by both ranks
        _train(Path(out) / "cut", seed=1 + rank, stop_at=5)
        result["cut_iteration"] = torch.load(Path(out) / "cut" / "checkpoint.pt", weights_only=True)["iteration"]
        result["resumed"] = _train(Path(out) / "cut", seed=7 + rank).policy.state_dict()
        try:  # 3 lanes cannot be split over 2 ranks
            _train(Path(out) / f"bad{rank}", lanes=3)
        except ConfigError as err:
            result["error"] = str(err)
        torch.save(result, Path(out) / f"bc{rank}.pt")
    finally:
        D.destroy()


def test_two_ranks_train_the_weights_of_one_process(tmp_path: Path) -> None:
    _spawn(_bc_worker, _free_port(), str(tmp_path))
    single = _train(tmp_path / "single")
    want = single.policy.state_dict()
    ranks = [torch.load(tmp_path / f"bc{rank}.pt", weights_only=True) for rank in range(WORLD)]
    worst = max(float((r["policy"][k] - v).abs().max()) for r in ranks for k, v in want.items())
    print(f"largest parameter difference, BC with 2 ranks x 2 lanes vs 1 process x 4 lanes after 8 steps: {worst:.3e}")
    assert worst < 1e-5
    for r in ranks:
        assert torch.allclose(r["hidden"], single.stream.hidden, atol=1e-5)  # the whole batch's carried state
        assert abs(r["loss"] - single.loop.last["loss"]) < 1e-5  # the logged loss is the batch's
    # only rank 0 wrote; both resumed from its checkpoint to the uninterrupted weights
    assert (tmp_path / "shared" / "checkpoint.pt").is_file()
    assert ranks[0]["cut_iteration"] == 3
    for r in ranks:
        assert max(float((r["resumed"][k] - v).abs().max()) for k, v in want.items()) < 1e-5
        assert "\n" not in r["error"] and "retrain.bc.lanes = 3" in r["error"] and "world size 2" in r["error"]
    assert not any((tmp_path / f"bad{rank}").exists() for rank in range(WORLD))


def test_one_process_is_unchanged_by_the_data_parallel_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No torchrun: no collective is called (they would raise without a process group)."""
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a collective in a world of one")

    monkeypatch.setattr(torch.distributed, "all_reduce", refuse)
    monkeypatch.setattr(torch.distributed, "broadcast", refuse)
    trainer = _train(tmp_path / "one")
    assert trainer.iteration == CONFIG["iterations"]
