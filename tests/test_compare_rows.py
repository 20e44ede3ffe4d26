"""`compare.py --arch NAME=ARCH`: any architecture as a row of Table 1 (issue 25, item 4)."""

from __future__ import annotations

from pathlib import Path

import pytest

from autonav.bench.compare import named_architecture
from autonav.errors import AutonavError
from autonav.search_space import Architecture, save_architecture


def test_a_row_comes_from_an_arch_string_or_an_architecture_json(tmp_path: Path) -> None:
    name, arch = named_architecture("median-random=S:c5-c1-c3-p3", (64, 64))
    assert name == "median-random" and arch.to_string() == "S:c5-c1-c3-p3" and arch.image_size == (64, 64)
    path = tmp_path / "found.json"
    save_architecture(Architecture.from_string("S:c7-c7-c1-c3", 4, 64), path, feature_dim=256)
    assert named_architecture(f"best_of_k={path}", (64, 64))[1].to_string() == "S:c7-c7-c1-c3"


@pytest.mark.parametrize("item,match", [("noequals", "expected NAME=ARCH"), ("bad name=S:c1-c1-c1-c1", "NAME=ARCH"),
                                        ("x=missing.json", "does not exist"), ("x=S:c9-c1-c1-c1", "c9")])
def test_a_bad_row_is_a_one_line_error(item: str, match: str) -> None:
    with pytest.raises(AutonavError, match=match):
        named_architecture(item, (64, 64))
