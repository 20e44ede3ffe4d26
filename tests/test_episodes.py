"""Episode files: generation rules, round trip, and every validation error (also through the CLI)."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import pytest

from autonav.cli import main
from autonav.episodes import (
    BANDS,
    Episode,
    generate_episodes,
    load_episodes,
    quaternion_to_yaw,
    save_episodes,
    scene_grid,
    yaw_to_quaternion,
)
from autonav.errors import EpisodeError
from autonav.sim.geodesic import distance_field, lookup
from autonav.sim.scene import generate_scene
from autonav.sim.splits import SPLITS, parse_scene_id


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 9, seed=3, episodes_per_scene=5)


def _write(path: Path, records: list[dict]) -> Path:
    path.write_bytes(gzip.compress(json.dumps({"episodes": records}).encode()))
    return path


def test_quaternion_round_trip() -> None:
    for yaw in (-3.0, -1.2, 0.0, 0.4, 3.1):
        assert quaternion_to_yaw(yaw_to_quaternion(yaw)) == pytest.approx(yaw)


def test_generated_episodes_follow_the_rules(episodes: list[Episode]) -> None:
    assert [ep.episode_id for ep in episodes] == [str(i) for i in range(9)]
    bands = [ep.info["difficulty"] for ep in episodes]
    assert sorted(bands) == sorted(["easy", "medium", "hard"] * 3)  # balanced
    assert {parse_scene_id(ep.scene_id) for ep in episodes} <= set(SPLITS["val"])
    grids = {}
    for ep in episodes:
        seed = parse_scene_id(ep.scene_id)
        grids.setdefault(seed, scene_grid(seed))
        grid = grids[seed]
        lo, hi = BANDS[ep.info["difficulty"]]
        d = lookup(distance_field(grid, ep.goal_xy), grid, ep.start_xy)
        assert math.isfinite(d) and lo <= d < hi  # reachable and in its band
        assert d == pytest.approx(ep.info["geodesic_distance"], abs=1e-6)
        assert ep.info["euclidean_distance"] == pytest.approx(math.dist(ep.start_xy, ep.goal_xy))
        assert grid.is_free(ep.start_xy) and grid.is_free(ep.goal_xy)
        assert ep.start_position[2] == 0.0 and ep.goal_image_pose is not None
    # Same seed, same episodes; episodes are grouped by scene.
    again = generate_episodes("val", 9, seed=3, episodes_per_scene=5)
    assert [e.to_dict() for e in again] == [e.to_dict() for e in episodes]
    scenes = [ep.scene_id for ep in episodes]
    assert scenes == sorted(scenes)


def test_near_straight_episodes_are_mostly_rejected() -> None:
    eps = generate_episodes("val", 12, seed=1, bands="easy", episodes_per_scene=12, straight_keep_fraction=0.0)
    assert all(ep.info["geodesic_distance"] / ep.info["euclidean_distance"] >= 1.1 for ep in eps)


def test_round_trip(tmp_path: Path, episodes: list[Episode]) -> None:
    path = tmp_path / "val.json.gz"
    save_episodes(path, episodes)
    raw = json.loads(gzip.decompress(path.read_bytes()))
    assert set(raw) == {"episodes"}
    assert set(raw["episodes"][0]) >= {"episode_id", "scene_id", "start_position", "start_rotation", "goals", "info"}
    loaded = load_episodes(path)
    assert [e.to_dict() for e in loaded] == [e.to_dict() for e in episodes]


def _valid_record(episodes: list[Episode]) -> dict:
    return episodes[0].to_dict()


@pytest.mark.parametrize(
    "mutate, expected",
    [
        (lambda r: r.pop("goals"), "missing field 'goals'"),
        (lambda r: r.update(start_position=[1.0, 2.0]), "'start_position': expected a list of 3"),
        (lambda r: r.update(start_rotation=[1.0, 0.0, 0.0, 0.0]), "unit quaternion about +z"),
        (lambda r: r.update(scene_id="gibson/Adrian"), "unknown scene"),
        (lambda r: r.update(goals=[]), "'goals' must be a non-empty list"),
    ],
)
def test_malformed_episode_names_file_and_id(tmp_path: Path, episodes: list[Episode], mutate, expected: str) -> None:
    record = _valid_record(episodes)
    mutate(record)
    path = _write(tmp_path / "bad.json.gz", [record])
    with pytest.raises(EpisodeError) as err:
        load_episodes(path)
    message = str(err.value)
    assert expected in message and str(path) in message and f"episode {record['episode_id']}" in message
    assert "\n" not in message


def test_start_inside_obstacle(tmp_path: Path, episodes: list[Episode]) -> None:
    record = _valid_record(episodes)
    wall = generate_scene(parse_scene_id(record["scene_id"])).walls[0]
    record["start_position"] = [wall.x, wall.y, 0.0]
    path = _write(tmp_path / "wall.json.gz", [record])
    with pytest.raises(EpisodeError, match=r"episode 0: start position .* inside an obstacle"):
        load_episodes(path)


def test_file_level_errors(tmp_path: Path, episodes: list[Episode]) -> None:
    with pytest.raises(EpisodeError, match="not found"):
        load_episodes(tmp_path / "missing.json.gz")
    (tmp_path / "plain.json.gz").write_text("{}")
    with pytest.raises(EpisodeError, match="not a gzip-compressed JSON"):
        load_episodes(tmp_path / "plain.json.gz")
    (tmp_path / "list.json.gz").write_bytes(gzip.compress(b"[1, 2]"))
    with pytest.raises(EpisodeError, match="at the top level"):
        load_episodes(tmp_path / "list.json.gz")
    record = _valid_record(episodes)
    with pytest.raises(EpisodeError, match="duplicate episode_id"):
        load_episodes(_write(tmp_path / "dup.json.gz", [record, record]))
    with pytest.raises(EpisodeError, match="unknown difficulty band 'extreme'"):
        generate_episodes("val", 3, bands="easy,extreme")
    with pytest.raises(EpisodeError, match="unknown split"):
        generate_episodes("holdout", 3)


def test_cli_generate_and_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "eps" / "val.json.gz"
    assert main(["episodes", "--split", "val", "--num", "4", "--out", str(out), "--seed", "2", "--bands", "easy,medium"]) == 0
    assert len(load_episodes(out)) == 4
    assert "4 episodes" in capsys.readouterr().out
    assert main(["episodes", "--check", str(out)]) == 0
    assert "4 valid episodes" in capsys.readouterr().out


def test_cli_errors_exit_2(tmp_path: Path, episodes: list[Episode], capsys: pytest.CaptureFixture[str]) -> None:
    record = _valid_record(episodes)
    record.pop("start_rotation")
    bad = _write(tmp_path / "bad.json.gz", [record])
    assert main(["episodes", "--check", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("autonav episodes: error:") and str(bad) in err and "episode 0" in err
    assert len(err.splitlines()) == 1
    assert main(["episodes", "--num", "3", "--out", str(tmp_path / "x.json.gz"), "--bands", "nope"]) == 2
    assert "unknown difficulty band" in capsys.readouterr().err
