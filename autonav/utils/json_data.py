"""The one JSON sanitiser: any result, provenance or config tree as a JSON file reads it back.

Run folders compare what they wrote with what they would write now (provenance, ``config.yaml``), and a
resumed stage must compare equal to a fresh one, so every record goes through the same round trip: tuples
become lists, mapping keys strings, numbers plain ``int`` / ``float``. Results files are strict JSON as well
(``finite=True``): NaN and infinities (a confidence interval of one episode) become ``null``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from typing import Any


def _finite(obj: Any, finite: bool) -> Any:
    """``obj`` with every mapping a dict and every tuple a list; with ``finite``, NaN / inf floats as None."""
    if isinstance(obj, float):
        return obj if not finite or math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: _finite(v, finite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, finite) for v in obj]
    return obj


def json_plain(obj: Any, *, finite: bool = False, default: Callable[[Any], Any] | None = None) -> Any:
    """``obj`` as ``json.loads(json.dumps(obj))`` gives it back (module docstring).

    ``finite``: NaN and infinities become None first, so the result dumps as strict JSON (``allow_nan=False``).
    ``default``: what ``json.dumps`` makes of a value JSON cannot hold (e.g. ``str``); without it such a value
    is a TypeError.
    """
    return json.loads(json.dumps(_finite(obj, finite), default=default))


def json_safe(obj: Any) -> Any:
    """``json_plain(obj, finite=True)``: how results files (``results.json``, validation histories) are written."""
    return json_plain(obj, finite=True)


__all__ = ["json_plain", "json_safe"]
