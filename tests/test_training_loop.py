"""The one training loop (autonav.utils.training): cadences, the end-of-run validation, kind-checked resume."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from autonav.config import ConfigValueError, from_dict
from autonav.errors import CheckpointError, ConfigError
from autonav.experiment import ExperimentConfig
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.training import TrainingLoop, TruncatedBPTTConfig


class Writer:
    def __init__(self) -> None:
        self.scalars: list[tuple[str, float, int]] = []

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.scalars.append((tag, value, step))


class Toy:
    """A trainer whose whole state is a counter and a running sum, with hooks that record when they ran."""

    def __init__(self, path: Path, total: int, kind: str = "toy", validate_every: int = 0, **cadence: int) -> None:
        self.writer = Writer()
        self.loop = TrainingLoop(kind, path, total, log_every=cadence.get("log_every", 3),
                                 checkpoint_every=cadence.get("checkpoint_every", 4), validate_every=validate_every,
                                 writer=self.writer, prefix="toy", progress=False)
        self.x = torch.zeros(())
        self.saved_at: list[int] = []
        self.validated_at: list[int] = []

    def step(self) -> dict[str, float]:
        self.x += 1
        values = {"loss": float(self.x)}
        if int(self.x) % 2 == 0:  # a scalar that only some iterations report
            values["even"] = float(self.x)
        return values

    def state(self) -> dict:
        self.saved_at.append(self.loop.iteration)
        return {"x": self.x.clone()}

    def load(self, state: dict) -> None:
        self.x = state["x"].clone()

    def validate(self, iteration: int) -> dict[str, float]:
        self.validated_at.append(iteration)
        return {"score": float(self.x)}

    def run(self, resume: bool = False, validate: bool = True, callback=None) -> None:
        if resume:
            self.loop.resume(self.load)
        self.loop.run(self.step, self.state, self.validate if validate else None, callback)


def test_cadences_of_log_validation_and_checkpoint(tmp_path: Path) -> None:
    toy = Toy(tmp_path / "checkpoint.pt", 10, validate_every=4, log_every=3, checkpoint_every=4)
    toy.run()
    assert [h["iteration"] for h in toy.loop.history] == [3, 6, 9, 10]  # every 3 and after the last
    assert toy.loop.history[0] == {"iteration": 3, "loss": 2.0, "even": 2.0}  # even: iteration 2 only
    assert toy.loop.history[2] == {"iteration": 9, "loss": 8.0, "even": 8.0}
    assert toy.loop.history[-1] == {"iteration": 10, "loss": 9.0, "even": 9.0}  # the last 3, 8 to 10
    assert toy.loop.last == {"loss": 9.0, "even": 9.0}
    assert toy.validated_at == [4, 8, 10]
    assert toy.saved_at == [4, 8, 10]
    assert [v["iteration"] for v in toy.loop.validations] == [4, 8, 10] and toy.loop.validations[0]["score"] == 4.0
    tags = {tag for tag, _, _ in toy.writer.scalars}
    assert tags == {"toy/loss", "toy/even", "val/score"}
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["kind"] == "toy" and state["iteration"] == 10 and float(state["x"]) == 10.0


def test_validation_runs_at_the_end_even_without_a_cadence(tmp_path: Path) -> None:
    toy = Toy(tmp_path / "checkpoint.pt", 5, validate_every=0)
    toy.run()
    assert toy.validated_at == [5]
    # resumed at its end, already validated there: nothing runs again
    again = Toy(tmp_path / "checkpoint.pt", 5, validate_every=0)
    again.run(resume=True)
    assert again.validated_at == [] and again.saved_at == [] and float(again.x) == 5.0
    # a finished run that never validated validates once when resumed with a validation, and saves that
    plain = Toy(tmp_path / "plain.pt", 5)
    plain.run(validate=False)
    late = Toy(tmp_path / "plain.pt", 5)
    late.run(resume=True)
    assert late.validated_at == [5] and late.saved_at == [5]
    assert [v["iteration"] for v in load_checkpoint(tmp_path / "plain.pt")["validations"]] == [5]


def test_a_killed_run_resumes_to_the_uninterrupted_one(tmp_path: Path) -> None:
    whole = Toy(tmp_path / "whole.pt", 11, validate_every=5, log_every=4, checkpoint_every=3)
    whole.run()

    def die(iteration: int, _values) -> None:
        if iteration == 7:
            raise KeyboardInterrupt

    cut = Toy(tmp_path / "cut.pt", 11, validate_every=5, log_every=4, checkpoint_every=3)
    with pytest.raises(KeyboardInterrupt):
        cut.run(callback=die)
    state = load_checkpoint(tmp_path / "cut.pt")
    assert state["iteration"] == 6 and [v["loss"] for v in state["window"]] == [3.0, 4.0, 5.0, 6.0]
    resumed = Toy(tmp_path / "cut.pt", 11, validate_every=5, log_every=4, checkpoint_every=3)
    resumed.run(resume=True)
    assert float(resumed.x) == float(whole.x) == 11.0
    assert resumed.loop.history == whole.loop.history
    assert resumed.loop.validations == whole.loop.validations
    assert [h["iteration"] for h in whole.loop.history] == [4, 8, 11]
    assert [h["loss"] for h in whole.loop.history] == [2.5, 6.5, 9.5]
    assert resumed.validated_at == [10, 11]


def test_resume_continues_the_iteration_count(tmp_path: Path) -> None:
    short = Toy(tmp_path / "checkpoint.pt", 3)
    short.run()
    longer = Toy(tmp_path / "checkpoint.pt", 6)
    assert longer.loop.resume(longer.load) and longer.loop.iteration == 3
    longer.loop.run(longer.step, longer.state)
    assert longer.loop.iteration == 6 and float(longer.x) == 6.0
    assert [h["iteration"] for h in longer.loop.history] == [3, 6]
    assert not Toy(tmp_path / "none.pt", 3).loop.resume(lambda state: None)  # no checkpoint: a fresh start


def test_resume_refuses_another_kind_in_one_line(tmp_path: Path) -> None:
    Toy(tmp_path / "checkpoint.pt", 2, kind="retrain-bc").run()
    other = Toy(tmp_path / "checkpoint.pt", 4, kind="topological-il")
    with pytest.raises(CheckpointError, match="kind 'retrain-bc', this run resumes only 'topological-il'") as info:
        other.run(resume=True)
    assert "\n" not in str(info.value) and other.loop.iteration == 0
    save_checkpoint(tmp_path / "old.pt", {"iteration": 2, "x": torch.zeros(())})  # written before kinds
    with pytest.raises(CheckpointError, match="no kind"):
        Toy(tmp_path / "old.pt", 4).run(resume=True)


def test_truncated_bptt_fields_keep_their_yaml_keys_and_bounds() -> None:
    config = from_dict(ExperimentConfig, {
        "search": {"iterations": 9, "chunk_len": 4, "lanes": 2, "grad_clip": 0.5, "log_every": 3},
        "retrain": {"bc": {"chunk_len": 8, "lanes": 3, "checkpoint_every": 5, "lr": 1e-3}},
        "topological": {"il": {"chunk_len": 6, "grad_clip": 2.0, "weight_decay": 0.0}},
    })
    assert (config.search.chunk_len, config.search.lanes, config.search.grad_clip) == (4, 2, 0.5)
    assert (config.retrain.bc.chunk_len, config.retrain.bc.checkpoint_every) == (8, 5)
    assert (config.topological.il.chunk_len, config.topological.il.iterations) == (6, 600)  # its own default
    for section in (config.search, config.retrain.bc, config.topological.il):
        assert isinstance(section, TruncatedBPTTConfig)
    with pytest.raises(ConfigValueError, match="^lanes: expected >= 1, got 0$"):
        TruncatedBPTTConfig(lanes=0)
    with pytest.raises(ConfigError, match=r"^search\.grad_clip: expected > 0, got 0.0$"):
        from_dict(ExperimentConfig, {"search": {"grad_clip": 0.0}})
