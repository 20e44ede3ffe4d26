import pytest

from autonav.errors import EpisodeError
from autonav.sim.splits import SPLITS, parse_scene_id, scene_id, scene_seeds, split_of


def test_splits_are_disjoint_and_cover_named_ranges():
    names = list(SPLITS)
    assert names == ["train", "val", "test"]
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not set(SPLITS[a]) & set(SPLITS[b])
    assert split_of(SPLITS["val"].start) == "val"
    assert split_of(SPLITS["test"].stop - 1) == "test"


def test_scene_id_round_trip_and_errors():
    assert scene_id(42) == "procgen/00042"
    assert parse_scene_id("procgen/00042") == 42
    for bad in ["procgen/42", "gibson/00042", "", "procgen/000042"]:
        with pytest.raises(EpisodeError, match="scene_id"):
            parse_scene_id(bad)
    with pytest.raises(EpisodeError):
        scene_seeds("nope", 3)


def test_scene_seeds_are_a_prefix_of_the_split():
    seeds = scene_seeds("val", 5)
    assert seeds == list(SPLITS["val"][:5])
    assert all(split_of(s) == "val" for s in seeds)
