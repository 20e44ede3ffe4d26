"""Episode sets (issue 15, items 13 and 14): sampling never gives up on a scene that can hold the band,
defaults spread episodes over many scenes, the scenes can be chosen, and generated files say which."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

import autonav.episodes as episodes_module
from autonav.cli import main
from autonav.episodes import BANDS, generate_episodes, longest_geodesic, sample_episode, scene_grid
from autonav.errors import EpisodeError
from autonav.sim.geodesic import distance_field
from autonav.sim.occupancy import OccupancyGrid
from stand_ins import save_tiny_agent


def open_room(side_m: float = 3.0) -> OccupancyGrid:
    """One empty square room: every start-goal pair in it is near-straight."""
    cells = int(round(side_m / 0.05))
    free = np.zeros((cells + 4, cells + 4), dtype=bool)
    free[2:-2, 2:-2] = True
    return OccupancyGrid(free, 0.05, (0.0, 0.0))


def cached_field(grid: OccupancyGrid):  # noqa: ANN201 - a callable like the simulator's cached field
    memo: dict[tuple[float, float], np.ndarray] = {}

    def field(goal: tuple[float, float]) -> np.ndarray:
        if goal not in memo:
            memo[goal] = distance_field(grid, goal)
        return memo[goal]

    return field


# -- item 13 ------------------------------------------------------------------------------------------------------


def test_fifty_consecutive_seeds_in_three_bands_never_fail() -> None:
    """Seeds 0-49 x easy/medium/hard with the cheap first draws cut to one goal and one start, so that every
    draw that misses falls through to the thorough search: none may come back empty."""
    grid = scene_grid(80000)  # the smallest val scene the tests use: one distance field takes ~20 ms
    field = cached_field(grid)
    for seed in range(50):
        for band in BANDS:
            ep = sample_episode(grid, field, np.random.default_rng(seed), band, str(seed), "procgen/80000",
                                straight_keep_fraction=0.0, max_goal_tries=1, starts_per_goal=1)
            assert ep is not None, (seed, band)
            lo, hi = BANDS[band]
            ratio = ep.info["geodesic_distance"] / ep.info["euclidean_distance"]
            assert lo <= ep.info["geodesic_distance"] < hi and ratio >= 1.1, (seed, band, ep.info)


def test_a_seed_that_used_to_give_up_in_an_open_test_scene() -> None:
    """Seed 34 of this sweep raised "could not sample a 'easy' episode ... in scene procgen/90000"."""
    eps = generate_episodes("test", 6, seed=34, episodes_per_scene=6, straight_keep_fraction=0.0)
    assert len(eps) == 6 and {ep.info["difficulty"] for ep in eps} == set(BANDS)


def test_a_room_without_bent_paths_still_yields_its_bands() -> None:
    grid = open_room(3.0)
    field = cached_field(grid)
    ep = sample_episode(grid, field, np.random.default_rng(0), "easy", "0", "procgen/00000", straight_keep_fraction=0.0)
    assert ep is not None and 1.5 <= ep.info["geodesic_distance"] < 3.0
    assert sample_episode(grid, field, np.random.default_rng(0), "hard", "0", "procgen/00000") is None
    assert longest_geodesic(grid, field) == pytest.approx(3.0 * 2**0.5, abs=0.15)


def test_only_a_band_the_distance_field_cannot_hold_is_refused(monkeypatch) -> None:
    monkeypatch.setattr(episodes_module, "scene_grid", lambda seed, sim_config=None: open_room(3.0))
    assert len(generate_episodes("test", 4, seed=3, bands="easy,medium")) == 4
    with pytest.raises(EpisodeError, match=r"scene procgen/90000 of split test cannot hold a 'hard' episode "
                                           r"\(5.0-10.0 m\): its longest walkable distance is 4.\d m"):
        generate_episodes("test", 2, seed=3, bands="hard")


def test_earlier_seeds_give_the_same_episodes_as_before() -> None:
    """The thorough search only runs where the old draws gave up, so existing episode files stay valid."""
    eps = generate_episodes("val", 3, seed=5, episodes_per_scene=3)
    assert [round(ep.info["geodesic_distance"], 4) for ep in eps] == [3.6064, 8.6178, 1.7792]  # as on 9502e98


# -- item 14 ------------------------------------------------------------------------------------------------------


def read(path: Path) -> dict:
    return json.loads(gzip.decompress(path.read_bytes()))


def test_episodes_default_to_ten_per_scene_and_record_their_scenes(tmp_path) -> None:
    out = tmp_path / "val.json.gz"
    assert main(["episodes", "--split", "val", "--num", "20", "--bands", "easy", "--out", str(out)]) == 0
    document = read(out)
    assert document["scenes"] == ["procgen/80000", "procgen/80001"]
    assert document["generator"]["episodes_per_scene"] == 10 and document["generator"]["scene_offset"] == 0
    assert main(["episodes", "--check", str(out)]) == 0  # the extra keys read back


def test_a_scene_offset_holds_out_fresh_scenes(tmp_path, capsys) -> None:
    out = tmp_path / "fresh.json.gz"
    assert main(["episodes", "--split", "val", "--num", "4", "--episodes-per-scene", "2", "--scene-offset", "7",
                 "--bands", "easy", "--out", str(out)]) == 0
    assert read(out)["scenes"] == ["procgen/80007", "procgen/80008"]
    assert "2 scenes (procgen/80007 ... procgen/80008)" in capsys.readouterr().out
    assert {ep.scene_id for ep in generate_episodes("test", 3, scene_offset=9990, episodes_per_scene=1)} == {
        "procgen/99990", "procgen/99991", "procgen/99992"}


@pytest.mark.slow
def test_eval_defaults_to_five_per_scene_and_records_scenes(tmp_path) -> None:
    agent = save_tiny_agent(tmp_path / "agent.pt")
    out = tmp_path / "r.json"
    assert main(["eval", "--checkpoint", str(agent), "--episodes", "6", "--scene-offset", "4", "--out", str(out),
                 "--workers", "0", "--maps", "0", "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    assert doc["scenes"] == ["procgen/90004", "procgen/90005"] and doc["episodes_per_scene"] == 5
    assert doc["scene_offset"] == 4 and {r["scene_id"] for r in doc["episodes"]} == set(doc["scenes"])
