"""Declarative bounds on config fields (``autonav.config.bounded``): one check for YAML and for direct use."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, get_args, get_type_hints

import pytest

from autonav.auxiliary.collect import CollectionSettings
from autonav.config import BOUNDS, Bounds, ConfigValueError, bounded, check_bounds, from_dict
from autonav.envs.config import ImageNavConfig, PointNavConfig, RewardConfig
from autonav.errors import ConfigError
from autonav.retrain.config import RetrainDaggerConfig, RetrainPPOConfig
from autonav.rl.config import PPOConfig
from autonav.experiment import ExperimentConfig
from autonav.sim.simulator import SimConfig
from autonav.topological.memory import MemoryConfig


@dataclass
class Toy:
    count: int = bounded(1, ge=1)
    share: float = bounded(0.5, ge=0.0, lt=1.0)
    rate: float = bounded(0.1, gt=0.0)
    limit: float | None = bounded(None, le=10.0)
    layers: int = bounded(2, ge=1, integer=True)
    free: float = 0.0

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class Outer:
    toy: Toy = dataclasses.field(default_factory=Toy)


def test_from_dict_names_the_dotted_key_and_the_bound() -> None:
    with pytest.raises(ConfigError, match=r"^toy\.count: expected >= 1, got 0$"):
        from_dict(Outer, {"toy": {"count": 0}})
    with pytest.raises(ConfigError, match=r"^retrain\.dagger\.rounds: expected >= 1, got 0$"):
        from_dict(ExperimentConfig, {"retrain": {"dagger": {"rounds": 0}}})
    with pytest.raises(ConfigError, match=r"^sim\.hfov: expected a value in \(0, 180\), got 180.0$"):
        from_dict(ExperimentConfig, {"sim": {"hfov": 180}})


def test_direct_construction_raises_naming_the_field() -> None:
    for error in (ValueError, ConfigError):  # ValueError as the hand-written checks; ConfigError for the CLI
        with pytest.raises(error, match=r"^rounds: expected >= 1, got 0$"):
            RetrainDaggerConfig(rounds=0)
    with pytest.raises(ConfigValueError, match=r"^share: expected a value in \[0, 1\), got 1.5$") as info:
        Toy(share=1.5)
    assert info.value.field == "share"


def test_inclusive_bound_admits_its_value_exclusive_bound_refuses_it() -> None:
    assert Toy(count=1, share=0.0).count == 1  # ge, ge: on the bound
    assert from_dict(Toy, {"count": 1, "share": 0.0, "limit": 10.0}).limit == 10.0  # le
    with pytest.raises(ConfigError, match=r"^share: expected a value in \[0, 1\), got 1.0$"):
        from_dict(Toy, {"share": 1.0})  # lt
    with pytest.raises(ConfigValueError, match=r"^rate: expected > 0, got 0.0$"):
        Toy(rate=0.0)  # gt
    assert SimConfig(grid_resolution=0.05).grid_resolution == 0.05
    with pytest.raises(ValueError, match="grid_resolution"):
        SimConfig(grid_resolution=0.0)


def test_unbounded_field_is_untouched() -> None:
    assert Toy(free=-1e9).free == -1e9
    assert from_dict(Toy, {"free": math.inf}).free == math.inf
    assert RewardConfig(slack=-100.0, success_bonus=-5.0).slack == -100.0
    assert not dataclasses.fields(Toy)[-1].metadata


def test_null_integer_and_nan() -> None:
    assert Toy(limit=None).limit is None and MemoryConfig(max_nodes=None).max_nodes is None
    with pytest.raises(ConfigValueError, match=r"^limit: expected <= 10 or null, got 11$"):
        Toy(limit=11)
    with pytest.raises(ConfigValueError, match=r"^count: expected >= 1, got None$"):
        Toy(count=None)  # type: ignore[arg-type]  # None only where the type admits it
    for bad in (2.5, True):
        with pytest.raises(ConfigValueError, match=r"^layers: expected an int >= 1, got"):
            Toy(layers=bad)  # type: ignore[arg-type]
    for bad in (math.nan, math.inf):  # gt=0 admitted inf before issue 28
        with pytest.raises(ConfigValueError, match=f"rate: expected a finite number, got {bad}"):
            Toy(rate=bad)
    with pytest.raises(ConfigValueError, match="rate: expected at most 1,000,000,000"):
        Toy(rate=1e308)
    with pytest.raises(ConfigValueError, match="rate: expected > 0, got 'fast'"):
        Toy(rate="fast")  # type: ignore[arg-type]


def test_cross_field_checks_are_rekeyed_by_from_dict() -> None:
    with pytest.raises(ConfigError, match=r"^retrain\.ppo\.num_minibatches: minibatches hold whole envs"):
        from_dict(ExperimentConfig, {"retrain": {"ppo": {"num_minibatches": 3, "num_envs": 2}}})
    with pytest.raises(ConfigError, match=r"^sim\.near: expected < far \(1.0\), got 2.0$"):
        from_dict(ExperimentConfig, {"sim": {"near": 2.0, "far": 1.0}})


def test_bounds_describe_and_refuse_two_lower_bounds() -> None:
    assert Bounds(ge=1).describe() == ">= 1"
    assert Bounds(gt=0.0, le=0.05).describe() == "a value in (0, 0.05]"
    assert Bounds(ge=0, integer=True).describe() == "an int >= 0"
    assert Bounds(lt=2.5).describe() == "< 2.5"
    with pytest.raises(ValueError, match="at most one"):
        Bounds(ge=0, gt=0)


def _config_classes() -> list[type]:
    """Every dataclass reachable from ExperimentConfig's fields, plus the configs built outside it."""
    found: list[type] = []
    todo: list[Any] = [ExperimentConfig, PPOConfig, ImageNavConfig, PointNavConfig, CollectionSettings]
    while todo:
        tp = todo.pop()
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            if tp not in found:
                found.append(tp)
                todo.extend(get_type_hints(tp).values())
        else:
            todo.extend(get_args(tp))
    return found


def _outside(bounds: Bounds) -> Any:
    if bounds.gt is not None:
        return bounds.gt
    if bounds.ge is not None:
        return bounds.ge - 1
    return bounds.lt if bounds.lt is not None else bounds.le + 1  # type: ignore[operator]


@pytest.mark.parametrize("cls", _config_classes(), ids=lambda c: c.__name__)
def test_every_bound_is_enforced_on_direct_construction(cls: type) -> None:
    """Each class with bounded fields calls check_bounds, and a redefined field keeps its base's bounds."""
    for f in dataclasses.fields(cls):
        bounds = f.metadata.get(BOUNDS)
        if bounds is None:
            continue
        with pytest.raises(ConfigValueError, match=rf"^{f.name}: expected "):
            cls(**{f.name: _outside(bounds)})
    for base in cls.__mro__[1:]:
        if dataclasses.is_dataclass(base):
            for f in dataclasses.fields(base):
                mine = next(g for g in dataclasses.fields(cls) if g.name == f.name)
                assert mine.metadata.get(BOUNDS) == f.metadata.get(BOUNDS), f"{cls.__name__}.{f.name}"


def test_redefined_fields_keep_their_bounds() -> None:
    with pytest.raises(ConfigValueError, match="^lr: expected > 0"):
        RetrainPPOConfig(lr=0.0)
    with pytest.raises(ConfigValueError, match="^success_distance: expected > 0"):
        ImageNavConfig(success_distance=0.0)
