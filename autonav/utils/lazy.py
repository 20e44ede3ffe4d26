"""Lazily exported package names: ``from autonav.retrain import run_retrain`` without importing everything.

A package ``__init__`` lists ``{name: module}`` and sets ``__getattr__ = lazy_getattr(__name__, exports)``;
a name is imported from its module on first access and cached in the package's namespace. Packages use it
to break import cycles (a config that embeds another stage's config) and to keep ``import`` cheap.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_getattr(package: str, exports: Mapping[str, str]) -> Callable[[str], Any]:
    """A module-level ``__getattr__`` (PEP 562) resolving ``exports`` on first use."""

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__


__all__ = ["lazy_getattr"]
