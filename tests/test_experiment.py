"""The root config of every run (redesign issue 13, item 1): :class:`autonav.experiment.ExperimentConfig`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from autonav.auxiliary.config import AuxiliaryConfig, FramesConfig
from autonav.dsac.config import DSACConfig
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig, config_difference, load_experiment_config
from autonav.policy.config import DemoConfig
from autonav.retrain.config import RetrainConfig
from autonav.search.config import BCSearchConfig
from autonav.search_space.config import EncoderConfig
from autonav.sim.simulator import SimConfig
from autonav.topological.config import TopologicalConfig


def test_the_sections_and_their_homes() -> None:
    """Same YAML keys as the search config had, each section defined by the layer that reads it."""
    types = {f.name: f.type for f in dataclasses.fields(ExperimentConfig)}
    assert list(types) == ["seed", "sim", "encoder", "frames", "auxiliary", "demos", "search", "retrain",
                           "topological", "dsac"]
    config = ExperimentConfig()
    for name, cls in [("sim", SimConfig), ("encoder", EncoderConfig), ("frames", FramesConfig),
                      ("auxiliary", AuxiliaryConfig), ("demos", DemoConfig), ("search", BCSearchConfig),
                      ("retrain", RetrainConfig), ("topological", TopologicalConfig), ("dsac", DSACConfig)]:
        assert type(getattr(config, name)) is cls, name


def test_the_seed_reaches_the_auxiliary_stage() -> None:
    assert ExperimentConfig(seed=7).auxiliary.seed == 7
    assert dataclasses.replace(ExperimentConfig(seed=7), seed=3).auxiliary.seed == 3


def test_overrides_apply_before_validation(tmp_path: Path) -> None:
    path = tmp_path / "x.yaml"
    path.write_text("seed: 2\nsearch: {iterations: 5}\n")
    assert load_experiment_config(path) == ExperimentConfig(seed=2, search=BCSearchConfig(iterations=5))
    config = load_experiment_config(path, ["retrain.bc.iterations=40", "demos.bands=[easy]", "seed=4"])
    assert (config.retrain.bc.iterations, config.demos.bands, config.seed, config.auxiliary.seed) == (40, ["easy"], 4, 4)
    assert config_difference({"seed": 4, "search": {"iterations": 5}}, config) == ("demos.bands",
                                                                                 ["easy", "medium", "hard"], ["easy"])
    with pytest.raises(ConfigError, match=r"x\.yaml: retrain\.dagger\.rounds: expected >= 1, got 0"):
        load_experiment_config(path, ["retrain.dagger.rounds=0"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_experiment_config(path, ["seed"])
    with pytest.raises(ConfigError, match="override search.iterations.x: iterations is not a mapping"):
        load_experiment_config(path, ["search.iterations.x=1"])
