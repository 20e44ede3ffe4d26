"""Typed configuration from YAML: dataclasses are the schema.

Each stage declares its own small ``@dataclass`` of settings (CleanRL style: one field, one comment).
:func:`from_dict` builds such a dataclass from a plain mapping and rejects unknown keys, wrong types and
missing required fields with a :class:`~autonav.errors.ConfigError` that names the dotted key, e.g.
``searches/quick.yaml: stage1.lr: expected float, got 'fast'``. Nested dataclasses, ``list[...]``,
``tuple[...]``, ``Optional[...]`` and ``Literal[...]`` fields are supported; that is all the configs need.

A numeric field's range is declared on the field, ``rounds: int = bounded(3, ge=1)``, not checked by hand
in ``__post_init__``: :func:`from_dict` reports a value outside it under its dotted key
(``retrain.dagger.rounds: expected >= 1, got 0``), and :func:`check_bounds`, called first in each
``__post_init__``, refuses it when the dataclass is built directly. Checks that relate fields (``near < far``)
stay code there and raise :class:`ConfigValueError`, which :func:`from_dict` re-keys the same way.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from autonav.errors import ConfigError

T = TypeVar("T")

BOUNDS = "autonav.bounds"
"""The ``dataclasses.field`` metadata key under which :func:`bounded` stores a field's :class:`Bounds`."""

MAX_MAGNITUDE = 1e9
"""The largest value a bounded field without an upper bound admits. Why a cap at all: no count, rate or
weight of this framework is near a billion, so ``iterations: 1e30`` or ``weight_decay: 1e308`` is a typo
that would otherwise run until killed or train to NaN."""

SEED_MAX = 2**32 - 1
"""Seeds lie in ``[0, SEED_MAX]``: numpy's ``SeedSequence`` refuses negative seeds and torch refuses seeds
past 64 bits (a seed is also combined with offsets), so the range is checked where a seed is given."""


class ConfigValueError(ConfigError, ValueError):
    """A config dataclass refuses a value: ``field: detail``, e.g. ``rounds: expected >= 1, got 0``.

    A :class:`ConfigError`, so the CLI prints it on one line, and a ``ValueError``, as the hand-written
    ``__post_init__`` checks raised before; :func:`from_dict` prefixes ``field`` with the dotted key.
    """

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field, self.detail = field, detail


@dataclasses.dataclass(frozen=True)
class Bounds:
    """The interval a numeric config field must lie in (at most one lower and one upper bound).

    ``integer`` also requires an ``int`` that is not a bool (for fields that checked their type by hand).
    NaN lies in no interval, and a bounded field refuses +-inf and values past :data:`MAX_MAGNITUDE` when it
    has no upper bound of its own (see :meth:`problem`).
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    integer: bool = False

    def __post_init__(self) -> None:
        if (self.ge is not None and self.gt is not None) or (self.le is not None and self.lt is not None):
            raise ValueError(f"{self}: give at most one of ge/gt and one of le/lt")

    def admits(self, value: Any) -> bool:
        return self.problem(value) is None and self._inside(value)

    def problem(self, value: Any) -> str | None:
        """Why a number is refused whatever the interval says: not finite, or absurdly large; else None."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        if isinstance(value, float) and not math.isfinite(value):
            return "a finite number"
        if self.le is None and self.lt is None and abs(value) > MAX_MAGNITUDE:
            return f"at most {int(MAX_MAGNITUDE):,} (a larger value is surely a typo)"
        return None

    def _inside(self, value: Any) -> bool:
        if self.integer and (isinstance(value, bool) or not isinstance(value, int)):
            return False
        try:
            return bool((self.ge is None or value >= self.ge) and (self.gt is None or value > self.gt)
                        and (self.le is None or value <= self.le) and (self.lt is None or value < self.lt))
        except TypeError:  # not a number at all
            return False

    def describe(self) -> str:
        """What an error message expects: ``>= 1``, ``an int >= 0``, ``a value in [0, 1)``."""
        low = (">=", self.ge) if self.ge is not None else (">", self.gt) if self.gt is not None else None
        high = ("<=", self.le) if self.le is not None else ("<", self.lt) if self.lt is not None else None
        if low and high:
            left, right = "[" if low[0] == ">=" else "(", "]" if high[0] == "<=" else ")"
            return f"{'an int' if self.integer else 'a value'} in {left}{_number(low[1])}, {_number(high[1])}{right}"
        if low or high:
            op, bound = low or high  # type: ignore[misc]
            return f"{'an int ' if self.integer else ''}{op} {_number(bound)}"
        return "an int" if self.integer else "a number"


def bounded(default: T, *, ge: float | None = None, gt: float | None = None, le: float | None = None,
            lt: float | None = None, integer: bool = False) -> T:
    """A dataclass field defaulting to ``default`` whose value must satisfy the given bounds.

    Why: a range written once, beside the field and its docstring, is checked the same way by
    :func:`from_dict` (naming the dotted key) and by :func:`check_bounds` (direct construction), instead of
    by an ``if`` per field in ``__post_init__``. ``None`` passes when the field's type admits it.
    """
    return dataclasses.field(default=default, metadata={BOUNDS: Bounds(ge, gt, le, lt, integer)})


def check_bands(bands: Sequence[str], known: Sequence[str]) -> None:
    """Refuse an empty band list or an unknown band under its own index (``bands[1]``), which
    :func:`from_dict` and :func:`load_config` prefix with the section and the file: ``c.yaml: demos.bands[1]``."""
    if not bands:
        raise ConfigValueError("bands", f"expected a non-empty subset of {list(known)}, got []")
    for i, band in enumerate(bands):
        if band not in known:
            raise ConfigValueError(f"bands[{i}]", f"unknown difficulty band {band!r} (known: {', '.join(known)})")


def seed_field(default: int = 0) -> int:
    """A seed field: an int in ``[0, SEED_MAX]`` (why the range: :data:`SEED_MAX`)."""
    return bounded(default, ge=0, le=SEED_MAX, integer=True)


def seed_argument(text: str) -> int:
    """argparse ``type`` of a ``--seed`` flag: an int in ``[0, SEED_MAX]``, else one line with the range."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"expected an integer seed in [0, {SEED_MAX}], got {text!r}")
    return value


def check_bounds(obj: Any) -> None:
    """Raise :class:`ConfigValueError` for the first field of dataclass ``obj`` outside its :func:`bounded` range.

    Call it first in ``__post_init__``; it checks inherited fields too, so a subclass need not call it again.
    """
    for f in dataclasses.fields(obj):
        problem = _bound_problem(f, getattr(obj, f.name))
        if problem is not None:
            raise ConfigValueError(f.name, problem)


def _bound_problem(field: dataclasses.Field, value: Any) -> str | None:
    bounds: Bounds | None = field.metadata.get(BOUNDS)
    if bounds is None or bounds.admits(value):
        return None
    nullable = _admits_none(field.type)
    if value is None and nullable:
        return None
    got = repr(value) if isinstance(value, str) else str(value)
    if bounds.problem(value) is not None:
        return f"expected {bounds.problem(value)}, got {got}"
    return f"expected {bounds.describe()}{' or null' if nullable else ''}, got {got}"


def _admits_none(tp: Any) -> bool:
    if isinstance(tp, str):  # a postponed annotation, e.g. "int | None"
        return "None" in tp or tp.startswith("Optional[")
    return type(None) in get_args(tp)


def _number(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; every way a file can be unusable is a one-line ConfigError naming it.

    An empty file is refused rather than read as "all defaults" (it would start a full default search),
    and so is a key given twice (YAML would silently keep the second); ``{}`` asks for the defaults.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_UniqueKeyLoader)  # a SafeLoader
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (expected UTF-8 YAML)") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read config file ({err.strerror})") from None
    except _DuplicateKey as dup:
        raise ConfigError(f"{path}: key {dup.key!r} is given twice (lines {dup.first} and {dup.second})") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to be a config") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None
    if data is None:
        raise ConfigError(f"{path}: config file is empty (write {{}} to run with every default)")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


class _DuplicateKey(Exception):
    def __init__(self, key: object, first: int, second: int) -> None:
        super().__init__(key)
        self.key, self.first, self.second = key, first, second


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a mapping key given twice (PyYAML keeps the last one without a word)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[object, int] = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=deep)
            line = key_node.start_mark.line + 1
            if key in seen:
                raise _DuplicateKey(key, seen[key], line)
            seen[key] = line
        return super().construct_mapping(node, deep=deep)


def load_config(path: str | Path, cls: type[T]) -> T:
    """Load a YAML file into the dataclass ``cls``; errors are prefixed with the file name."""
    data = load_yaml(path)
    try:
        return from_dict(cls, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def from_dict(cls: type[T], data: Any, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data``, validating every key against the type hints."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or '<root>'}: expected a mapping, got {_describe(data)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields), key=str)  # keys may mix ints and strings ({7: 1, zzz: 1})
    if unknown:
        key = _join(prefix, str(unknown[0]))
        raise ConfigError(f"{key}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        key = _join(prefix, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], key)
            problem = _bound_problem(field, kwargs[name])
            if problem is not None:
                raise ConfigError(f"{key}: {problem}")
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key}: required key is missing")
    try:
        obj = cls(**kwargs)
    except ConfigValueError as err:  # a __post_init__ check that names its field
        raise ConfigError(f"{_join(prefix, err.field)}: {err.detail}") from None
    except (ValueError, TypeError) as err:  # other __post_init__ checks
        raise ConfigError(f"{prefix or '<root>'}: {err}") from None
    return obj


def to_dict(obj: Any) -> Any:
    """Plain-data view of a config dataclass (for provenance in checkpoints and JSON files)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


class _Absent:
    """Stands for a key one side of a comparison lacks (prints as ``<absent>``)."""

    def __repr__(self) -> str:
        return "<absent>"


ABSENT: Any = _Absent()
"""The value :func:`first_difference` reports for a key that one side lacks."""


def first_difference(saved: dict, current: dict) -> tuple[str, Any, Any] | None:
    """The first dotted key (``demos.bands[1]``) whose values differ, with both values; None if equal.

    Used to say *what* changed when a run folder refuses a config. Mappings are compared key by key in
    ``saved``'s order, then keys only ``current`` has; lists of equal length item by item.
    """
    return _difference(saved, current, "")


def _difference(a: Any, b: Any, key: str) -> tuple[str, Any, Any] | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for name in [*a, *(k for k in b if k not in a)]:
            found = _difference(a.get(name, ABSENT), b.get(name, ABSENT), _join(key, str(name)))
            if found is not None:
                return found
        return None
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            found = _difference(x, y, f"{key}[{i}]")
            if found is not None:
                return found
        return None
    if a != b:
        return (key or "<root>", a, b)
    return None


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _describe(value: Any) -> str:
    return f"{value!r}" if isinstance(value, (str, int, float, bool)) else type(value).__name__


def _convert(tp: Any, value: Any, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, key)
            except ConfigError as err:
                errors.append(str(err))
        raise errors[0] if len(errors) == 1 else ConfigError(f"{key}: expected {_name(tp)}, got {_describe(value)}")
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(f"{key}: expected one of {list(choices)}, got {_describe(value)}")
        return value
    if origin in (list, typing.List):
        (item_tp,) = get_args(tp) or (Any,)
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected a list, got {_describe(value)}")
        return [_convert(item_tp, v, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin in (tuple, typing.Tuple):
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (dict, typing.Dict):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {_describe(value)}")
        _, val_tp = get_args(tp) or (Any, Any)
        return {k: _convert(val_tp, v, f"{key}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {_describe(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected int, got {_describe(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected float, got {_describe(value)}")
        try:
            return float(value)
        except OverflowError:  # an int past float range, e.g. 10**400
            raise ConfigError(f"{key}: expected a finite number, got an integer of {len(str(value))} digits") from None
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected str, got {_describe(value)}")
        return value
    raise ConfigError(f"{key}: unsupported config type {_name(tp)}")


def _name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))
