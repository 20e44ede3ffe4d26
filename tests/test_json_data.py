"""The one JSON sanitiser (issue 26): what a record reads back as, and strict JSON for results files."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import MappingProxyType

import pytest

from autonav.utils.json_data import json_plain, json_safe


def test_json_plain_is_what_a_json_file_reads_back() -> None:
    record = {"size": (32, 32), 3: [1.5, (2,)], "nested": MappingProxyType({"nan": math.nan})}
    plain = json_plain(record)
    assert plain == {"size": [32, 32], "3": [1.5, [2]], "nested": {"nan": plain["nested"]["nan"]}}
    assert math.isnan(plain["nested"]["nan"])  # kept: only json_safe makes it strict
    assert plain == json.loads(json.dumps(plain))


def test_json_safe_writes_strict_json() -> None:
    report = {"ci95": math.nan, "hi": math.inf, "rows": [(-math.inf, 1.0)]}
    assert json_safe(report) == {"ci95": None, "hi": None, "rows": [[None, 1.0]]}
    json.dumps(json_safe(report), allow_nan=False)


def test_default_turns_what_json_cannot_hold() -> None:
    assert json_plain({"path": Path("a/b")}, default=str) == {"path": "a/b"}
    with pytest.raises(TypeError):
        json_plain({"path": Path("a/b")})
