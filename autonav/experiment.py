"""The root of every run: :class:`ExperimentConfig`, one section per component, composed from where each lives.

A named experiment is a YAML file in ``searches/`` whose keys mirror these dataclasses; every field has a
default, so a config lists only what it changes. :func:`load_experiment_config` validates it (unknown key,
wrong type, out of range -> one-line ``ConfigError`` naming the dotted key) and the top-level ``seed`` is
handed to every stage that draws random numbers, so one number fixes the whole experiment.

Each section is defined by the lowest layer that reads it, and each component is given only its own::

    seed          (here)                                    every stage
    sim           autonav.sim.simulator.SimConfig           every stage
    encoder       autonav.search_space.config.EncoderConfig search, retrain, topological
    frames        autonav.auxiliary.config.FramesConfig     search and retrain Stage 1
    auxiliary     autonav.auxiliary.config.AuxiliaryConfig  search and retrain Stage 1
    demos         autonav.policy.config.DemoConfig          search Stage 2, retrain BC
    search        autonav.search.config.BCSearchConfig      search Stage 2
    retrain       autonav.retrain.config.RetrainConfig      `autonav retrain` (gru)
    topological   autonav.topological.config.TopologicalConfig  `autonav retrain --agent topological`
    siamese       autonav.siamese.config.SiameseConfig      `autonav retrain --agent siamese-reward`
    dsac          autonav.dsac.config.DSACConfig            `autonav retrain --agent dsac`

This module sits in the stage layer (with ``autonav.search``, ``autonav.retrain``, ``autonav.topological``
and ``autonav.agents``, ``tests/test_import_layers.py``): it composes their sections, and their run drivers
take the whole experiment, so it can be neither above them nor below them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autonav.auxiliary.config import AuxiliaryConfig, FramesConfig
from autonav.config import from_dict, load_config, load_yaml, seed_field
from autonav.dsac.config import DSACConfig
from autonav.errors import ConfigError
from autonav.policy.config import DemoConfig
from autonav.retrain.config import RetrainConfig
from autonav.search.config import BCSearchConfig
from autonav.search_space.config import EncoderConfig
from autonav.siamese.config import SiameseConfig
from autonav.sim.simulator import SimConfig
from autonav.topological.config import TopologicalConfig


@dataclass
class ExperimentConfig:
    """A whole experiment: data collection, Stage 1 (auxiliary), Stage 2 (BC search) and the retrains."""

    seed: int = seed_field()
    """Fixes every random choice of every stage (copied into the stages' own seeds)."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Camera and agent (image size, FOV, step sizes) for every stage."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    auxiliary: AuxiliaryConfig = field(default_factory=AuxiliaryConfig)
    demos: DemoConfig = field(default_factory=DemoConfig)
    search: BCSearchConfig = field(default_factory=BCSearchConfig)
    retrain: RetrainConfig = field(default_factory=RetrainConfig)
    topological: TopologicalConfig = field(default_factory=TopologicalConfig)
    """The topological-memory agent (`autonav retrain --agent topological`), which plugs in a searched encoder."""
    siamese: SiameseConfig = field(default_factory=SiameseConfig)
    """The siamese-reward agent (`autonav retrain --agent siamese-reward`): an SCNN's reward for a DQN."""
    dsac: DSACConfig = field(default_factory=DSACConfig)
    """The target-driven siamese actor-critic (`autonav retrain --agent dsac`) on fixed scenes and targets."""

    def __post_init__(self) -> None:
        self.auxiliary = dataclasses.replace(self.auxiliary, seed=self.seed)


def config_difference(saved: object, config: ExperimentConfig) -> tuple[str, Any, Any] | None:
    """The first dotted key on which a run folder's saved ``config.yaml`` (plain data) and ``config`` differ,
    with the saved and the current value; None when the saved document describes ``config``.

    The saved document is read back through the schema first, so a field added to autonav after the folder
    was made compares at its default instead of making every older folder unresumable. A document the
    schema refuses is compared as it is, so the answer still names a key.
    """
    from autonav.config import first_difference, to_dict
    from autonav.utils.json_data import json_plain

    current = json_plain(to_dict(config), default=str)
    try:
        before = json_plain(to_dict(from_dict(ExperimentConfig, saved)), default=str)
    except (ConfigError, TypeError, ValueError):
        before = json_plain(saved, default=str) if isinstance(saved, dict) else saved
    if not isinstance(before, dict):
        return ("<root>", before, current)
    return first_difference(before, current)


def same_config(saved: object, config: ExperimentConfig) -> bool:
    """Whether a run folder's saved ``config.yaml`` (plain data) describes ``config``."""
    return config_difference(saved, config) is None


def load_experiment_config(path: str | Path, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Read and validate an experiment YAML (errors name the file and the dotted key).

    ``overrides`` are ``KEY=VALUE`` items (a dotted key, a YAML value) applied to the document before it is
    validated, e.g. ``retrain.bc.iterations=4000``.
    """
    if not overrides:
        return load_config(path, ExperimentConfig)
    data = load_yaml(path)
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE (a dotted key)")
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {key}: {part} is not a mapping")
        node[parts[-1]] = _yaml_value(value)
    try:
        return from_dict(ExperimentConfig, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def _yaml_value(text: str) -> Any:
    """An override's value as YAML reads it (``4000`` an int, ``[easy]`` a list, ``fast`` a string)."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        raise ConfigError(f"override value {text!r}: not valid YAML") from None


__all__ = ["ExperimentConfig", "config_difference", "load_experiment_config", "same_config"]
