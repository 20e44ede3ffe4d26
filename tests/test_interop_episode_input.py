"""Bad episode files (issue 28, item 5.8 and 5.14): one line naming the file and field, exit 2, no traceback.

Deeply nested JSON (in ``episodes --check`` and in ``eval``), a start on the goal, an unknown
``info.difficulty``, and mistyped distances in ``info``.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from autonav.cli import main
from autonav.episodes import MAX_INFO_DEPTH, Episode, generate_episodes, load_episodes
from autonav.errors import EpisodeError
from stand_ins import save_tiny_agent


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 2, seed=3, episodes_per_scene=2)


def _write(path: Path, text: str) -> Path:
    path.write_bytes(gzip.compress(text.encode()))
    return path


def _one_line_error(capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


def test_deeply_nested_json_in_episodes_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bomb = _write(tmp_path / "deep.json.gz", '{"episodes": ' + "[" * 200_000 + "]" * 200_000 + "}")
    assert main(["episodes", "--check", str(bomb)]) == 2
    _one_line_error(capsys, str(bomb), "nested too deeply")


def test_deeply_nested_info_is_refused_before_anything_recurses(tmp_path: Path, episodes: list[Episode],
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    record = episodes[0].to_dict()
    record["info"]["notes"] = json.loads("[" * 900 + "]" * 900)  # parses, but deep-copying it would overflow
    path = _write(tmp_path / "info.json.gz", json.dumps({"episodes": [record]}))
    assert main(["episodes", "--check", str(path)]) == 2
    _one_line_error(capsys, str(path), "episode 0", f"'info': nested deeper than {MAX_INFO_DEPTH} levels")
    record["info"]["notes"] = [[["fine"]]]
    assert load_episodes(_write(tmp_path / "shallow.json.gz", json.dumps({"episodes": [record]})))[0].info["notes"]


def test_deeply_nested_json_in_eval(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    agent = save_tiny_agent(tmp_path / "agent.pt")
    bomb = _write(tmp_path / "deep.json.gz", '{"episodes": [' + "{\"a\": " * 100_000 + "1" + "}" * 100_000 + "]}")
    code = main(["eval", "--checkpoint", str(agent), "--split", "val", "--episodes-file", str(bomb),
                 "--out", str(tmp_path / "r.json"), "--no-progress"])
    assert code == 2
    _one_line_error(capsys, str(bomb), "nested too deeply")
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("edit, message", [
    (lambda r: r.update(start_position=list(r["goals"][0]["position"])), "the start is on the goal"),
    (lambda r: r["info"].update(difficulty="extreme"),
     "info.difficulty 'extreme' is not a band (known: easy, medium, hard)"),
    (lambda r: r["info"].update(difficulty=3), "info.difficulty 3 is not a band"),
    (lambda r: r["info"].update(geodesic_distance="far"), "info.geodesic_distance must be a non-negative finite"),
    (lambda r: r["info"].update(euclidean_distance=-1.0), "info.euclidean_distance must be a non-negative finite"),
    (lambda r: r.update(info=[1, 2]), "'info' must be a mapping"),
])
def test_bad_episode_fields_are_refused(tmp_path: Path, episodes: list[Episode], capsys: pytest.CaptureFixture[str],
                                        edit, message: str) -> None:
    record = episodes[0].to_dict()
    edit(record)
    path = _write(tmp_path / "bad.json.gz", json.dumps({"episodes": [record]}))
    with pytest.raises(EpisodeError, match="episode 0") as err:
        load_episodes(path)
    assert message in str(err.value) and str(path) in str(err.value)
    assert main(["episodes", "--check", str(path)]) == 2
    _one_line_error(capsys, str(path), message)


def test_an_episode_without_difficulty_or_info_still_loads(tmp_path: Path, episodes: list[Episode]) -> None:
    """Habitat's own files carry no difficulty, and its ``to_json`` writes ``"info": null`` when there is none."""
    record = episodes[0].to_dict()
    record["info"] = None
    loaded = load_episodes(_write(tmp_path / "plain.json.gz", json.dumps({"episodes": [record]})))
    assert loaded[0].info == {} and loaded[0].goal_image_pose is None
