"""Habitat interop both ways (issue 28, item 1): our episode files against habitat-lab's reader and back.

Two levels. Always: the schema against habitat-lab's own attrs classes, mirrored here field for field
(``NavigationEpisode`` / ``NavigationGoal`` of ``habitat/core/dataset.py`` and ``habitat/tasks/nav/nav.py``,
identical in every 0.3.x wheel listed in :data:`CHECKED_VERSIONS`), and Habitat's frame against the formula
of its own GPS+compass sensor. Where habitat-lab is importable (it pins numpy 1.26 and gym 0.22, so it is not
an extra of this package; docs/interop.md says how to put it on ``PYTHONPATH``): its real
``PointNavDatasetV1.from_json`` / ``to_json`` and ``ImageGoalSensor``, in a subprocess with the compiled
habitat-sim modules stubbed, and the round trip ours -> habitat -> ours.
"""

from __future__ import annotations

import gzip
import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Optional

import attr
import numpy as np
import pytest

from autonav.cli import main
from autonav.envs.base import polar_goal
from autonav.episodes import (
    FRAME_KEY,
    HABITAT_FRAME,
    Episode,
    from_habitat_position,
    from_habitat_rotation,
    generate_episodes,
    load_episodes,
    save_episodes,
    to_habitat_position,
    to_habitat_rotation,
    yaw_to_quaternion,
)
from autonav.errors import EpisodeError

CHECKED_VERSIONS = ("0.3.20231024", "0.3.220241205", "0.3.320250127", "0.3.320260507")
"""habitat-lab wheels whose episode classes, ``PointNavDatasetV1.from_json`` and ``ImageGoalSensor`` were
compared with the mirror below (all four identical); the newest one also ran :func:`test_habitat_lab_reader`."""


# -- habitat-lab 0.3.x's episode classes, mirrored (same attrs fields, defaults and not-None validators) -------


def _not_none(instance: Any, attribute: attr.Attribute, value: Any) -> None:
    if value is None:
        raise ValueError(f"Argument '{attribute.name}' must be set")


@attr.s(auto_attribs=True)
class BaseEpisode:
    episode_id: str = attr.ib(default=None, validator=_not_none)
    scene_id: str = attr.ib(default=None, validator=_not_none)


@attr.s(auto_attribs=True, kw_only=True)
class HabitatEpisode(BaseEpisode):
    scene_dataset_config: str = attr.ib(default="default", validator=_not_none)
    additional_obj_config_paths: list[str] = attr.ib(factory=list, validator=_not_none)
    start_position: list[float] = attr.ib(default=None, validator=_not_none)
    start_rotation: list[float] = attr.ib(default=None, validator=_not_none)
    info: Optional[dict[str, Any]] = None  # noqa: UP007 - as habitat-lab writes it
    _shortest_path_cache: Any = attr.ib(init=False, default=None)


@attr.s(auto_attribs=True, kw_only=True)
class NavigationGoal:
    position: list[float] = attr.ib(default=None, validator=_not_none)
    radius: Optional[float] = None  # noqa: UP007


@attr.s(auto_attribs=True, kw_only=True)
class NavigationEpisode(HabitatEpisode):
    goals: list[NavigationGoal] = attr.ib(default=None, validator=_not_none)
    start_room: Optional[str] = None  # noqa: UP007
    shortest_paths: Optional[list[list[Any]]] = None  # noqa: UP007


def mirror_from_json(text: str) -> list[NavigationEpisode]:
    """What ``PointNavDatasetV1.from_json(text, scenes_dir=None)`` does with each episode."""
    episodes = []
    for record in json.loads(text)["episodes"]:
        episode = NavigationEpisode(**record)
        episode.goals = [NavigationGoal(**goal) for goal in episode.goals]
        episodes.append(episode)
    return episodes


def mirror_to_json(episodes: list[NavigationEpisode]) -> str:
    """What ``Dataset.to_json`` writes: every attrs field but the private shortest-path cache."""
    rows = [{k: v for k, v in attr.asdict(ep).items() if k != "_shortest_path_cache"} for ep in episodes]
    return json.dumps({"episodes": rows})


# -- fixtures and helpers ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 6, seed=3, episodes_per_scene=3)


def _text(path: Path) -> str:
    return gzip.decompress(path.read_bytes()).decode()


def _write_text(path: Path, text: str) -> Path:
    path.write_bytes(gzip.compress(text.encode()))
    return path


def assert_same_episodes(a: list[Episode], b: list[Episode]) -> None:
    """Equal ids, scenes and info; poses equal up to rounding (the frame conversion is a rotation)."""
    assert [(e.episode_id, e.scene_id, e.info) for e in a] == [(e.episode_id, e.scene_id, e.info) for e in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x.start_position, y.start_position, atol=1e-12)
        np.testing.assert_allclose(x.start_rotation, y.start_rotation, atol=1e-12)
        np.testing.assert_allclose([g["position"] for g in x.goals], [g["position"] for g in y.goals], atol=1e-12)
        assert (x.goal_image_pose is None) == (y.goal_image_pose is None)
        if x.goal_image_pose is not None and y.goal_image_pose is not None:
            for key in ("position", "rotation"):
                np.testing.assert_allclose(x.goal_image_pose[key], y.goal_image_pose[key], atol=1e-12)


# -- the schema -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("habitat_frame", [False, True])
def test_every_episode_builds_habitat_labs_classes(tmp_path: Path, episodes: list[Episode], habitat_frame: bool) -> None:
    path = tmp_path / "val.json.gz"
    save_episodes(path, episodes, generator={"split": "val"}, frame=HABITAT_FRAME if habitat_frame else "autonav-z-up")
    loaded = mirror_from_json(_text(path))  # raises TypeError on any key NavigationEpisode does not take
    assert len(loaded) == len(episodes)
    for ours, theirs in zip(episodes, loaded, strict=True):
        assert theirs.episode_id == ours.episode_id and theirs.scene_id == ours.scene_id
        assert len(theirs.start_position) == 3 and len(theirs.start_rotation) == 4
        assert theirs.info["geodesic_distance"] == ours.info["geodesic_distance"]
        assert "goal_image_pose" in theirs.info  # the ImageNav pose rides in info
        expected = to_habitat_position(ours.goals[0]["position"]) if habitat_frame else ours.goals[0]["position"]
        assert theirs.goals[0].position == pytest.approx(expected)


def test_older_files_with_a_top_level_goal_image_pose_still_load(tmp_path: Path, episodes: list[Episode]) -> None:
    records = []
    for ep in episodes:
        record = ep.to_dict()
        record["goal_image_pose"] = record["info"].pop("goal_image_pose")  # the layout before issue 28
        records.append(record)
    old = _write_text(tmp_path / "old.json.gz", json.dumps({"episodes": records}))
    with pytest.raises(TypeError, match="goal_image_pose"):  # why it moved: habitat-lab refused it
        mirror_from_json(_text(old))
    assert_same_episodes(load_episodes(old), episodes)


@pytest.mark.parametrize("habitat_frame", [False, True])
def test_round_trip_through_habitat_labs_to_json(tmp_path: Path, episodes: list[Episode], habitat_frame: bool) -> None:
    path = tmp_path / "ours.json.gz"
    save_episodes(path, episodes, frame=HABITAT_FRAME if habitat_frame else "autonav-z-up")
    back = _write_text(tmp_path / "back.json.gz", mirror_to_json(mirror_from_json(_text(path))))
    document = json.loads(_text(back))
    assert FRAME_KEY not in document  # habitat-lab keeps no top-level key: info.frame carries the frame
    assert document["episodes"][0]["start_room"] is None and document["episodes"][0]["goals"][0]["radius"] is None
    assert_same_episodes(load_episodes(back), episodes)


# -- Habitat's frame --------------------------------------------------------------------------------------------


def _rotate(q: list[float], v: np.ndarray) -> np.ndarray:
    """``quaternion_rotate_vector``: ``q v q*`` for ``q = [x, y, z, w]``."""
    u, w = np.asarray(q[:3]), q[3]
    return 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)


def _habitat_pointgoal(position: list[float], rotation: list[float], goal: list[float]) -> np.ndarray:
    """``IntegratedPointGoalGPSAndCompassSensor`` (POLAR, 2-d) of habitat-lab 0.3.x, with its own formulas."""
    direction = np.asarray(goal) - np.asarray(position)
    inverse = [-rotation[0], -rotation[1], -rotation[2], rotation[3]]
    agent = _rotate(inverse, direction)
    rho, phi = math.hypot(-agent[2], agent[0]), math.atan2(agent[0], -agent[2])
    return np.array([rho, -phi])


def test_habitat_frame_is_what_habitats_own_sensors_read(episodes: list[Episode]) -> None:
    for ep in episodes:
        start = to_habitat_position(ep.start_position)
        rotation = to_habitat_rotation(ep.start_rotation)
        assert start[1] == 0.0  # y is up: the floor is at height 0
        assert rotation[0] == 0.0 and rotation[2] == 0.0 and math.hypot(rotation[1], rotation[3]) == pytest.approx(1.0)
        # The agent looks along -z rotated by its quaternion; in our frame that is (cos yaw, sin yaw, 0).
        heading = _rotate(rotation, np.array([0.0, 0.0, -1.0]))
        yaw = ep.start_yaw
        np.testing.assert_allclose(heading, to_habitat_position([math.cos(yaw), math.sin(yaw), 0.0]), atol=1e-12)
        # Habitat's GPS+compass on the converted poses is our pointgoal sensor on ours.
        theirs = _habitat_pointgoal(start, rotation, to_habitat_position(ep.goals[0]["position"]))
        ours = polar_goal(ep.start_xy, yaw, ep.goal_xy)
        assert theirs[0] == pytest.approx(float(ours[0]), abs=1e-5)
        assert math.cos(theirs[1] - float(ours[1])) == pytest.approx(1.0, abs=1e-9)
    for yaw in (-3.1, -1.0, 0.0, 0.5, 2.0, 3.1):
        q = yaw_to_quaternion(yaw)
        assert from_habitat_rotation(to_habitat_rotation(q)) == pytest.approx(q, abs=1e-15)
    assert from_habitat_position(to_habitat_position([1.5, -2.0, 0.0])) == [1.5, -2.0, 0.0]
    assert to_habitat_rotation(yaw_to_quaternion(math.pi / 2)) == pytest.approx([0, 0, 0, 1])  # facing +y = -z


def test_the_frame_is_read_from_the_file(tmp_path: Path, episodes: list[Episode]) -> None:
    path = tmp_path / "hab.json.gz"
    save_episodes(path, episodes, frame=HABITAT_FRAME)
    document = json.loads(_text(path))
    assert document[FRAME_KEY] == HABITAT_FRAME and all(r["info"][FRAME_KEY] == HABITAT_FRAME for r in document["episodes"])
    assert_same_episodes(load_episodes(path), episodes)

    for record in document["episodes"]:  # the top-level key alone is enough
        del record["info"][FRAME_KEY]
    assert_same_episodes(load_episodes(_write_text(tmp_path / "top.json.gz", json.dumps(document))), episodes)

    del document[FRAME_KEY]  # no marker at all: Habitat poses read as ours are refused, with the fix
    with pytest.raises(EpisodeError, match=r"about \+z .*about \+y: a Habitat y-up file needs \"frame\""):
        load_episodes(_write_text(tmp_path / "bare.json.gz", json.dumps(document)))

    document[FRAME_KEY] = "left-handed"
    with pytest.raises(EpisodeError, match=r"'frame': unknown frame 'left-handed' \(known: autonav-z-up, habitat-y-up\)"):
        load_episodes(_write_text(tmp_path / "unknown.json.gz", json.dumps(document)))


def test_cli_habitat_frame(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "hab.json.gz"
    assert main(["episodes", "--split", "val", "--num", "3", "--habitat-frame", "--out", str(out)]) == 0
    assert json.loads(_text(out))[FRAME_KEY] == HABITAT_FRAME
    mirror_from_json(_text(out))
    assert main(["episodes", "--check", str(out)]) == 0
    assert "3 valid episodes" in capsys.readouterr().out
    assert main(["episodes", "--check", str(out), "--habitat-frame"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--habitat-frame: only with --out" in err and len(err.splitlines()) == 1


# -- habitat-lab itself, where it is importable -------------------------------------------------------------------

READER = r'''
"""Load autonav files with habitat-lab's PointNavDatasetV1 and ImageGoalSensor; write its to_json back."""
import gzip, importlib.abc, importlib.machinery, json, sys, types


class _Meta(type):  # any attribute, subscript or call of a stubbed compiled module is another stub
    def __getattr__(cls, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return _Meta(name, (_Stub,), {})
    def __getitem__(cls, item): return cls
    def __or__(cls, other): return cls
    def __ror__(cls, other): return cls
    def __iter__(cls): return iter(())


class _Stub(metaclass=_Meta):
    def __init__(self, *args, **kwargs): pass
    def __call__(self, *args, **kwargs): return _Stub()


class _Stubs(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """habitat-sim's compiled modules (no wheel) and what only drawing and physics need."""
    ROOTS = {"habitat_sim", "magnum", "corrade", "quaternion", "numba", "imageio_ffmpeg"}
    PREFIXES = ("habitat.utils.visualizations",)
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.ROOTS or name.startswith(self.PREFIXES):
            return importlib.machinery.ModuleSpec(name, self, is_package=True)
        return None
    def create_module(self, spec):
        module = types.ModuleType(spec.name)
        module.__path__ = []
        module.__getattr__ = lambda name: _Meta.__getattr__(_Stub, name)
        return module
    def exec_module(self, module): pass


sys.meta_path.insert(0, _Stubs())
from importlib.metadata import version
from habitat.datasets.pointnav.pointnav_dataset import PointNavDatasetV1
from habitat.tasks.nav.nav import ImageGoalSensor, NavigationEpisode, NavigationGoal


class _Sim:
    def get_observations_at(self, position, rotation):
        return {"rgb": list(position)}


report = {"version": version("habitat-lab"), "files": []}
for source, target in zip(sys.argv[1::2], sys.argv[2::2]):
    dataset = PointNavDatasetV1()
    with gzip.open(source, "rt") as handle:
        dataset.from_json(handle.read())
    sensor = types.SimpleNamespace(_sim=_Sim(), _rgb_sensor_uuid="rgb")
    report["files"].append({
        "episodes": len(dataset.episodes),
        "types": sorted({type(e).__name__ for e in dataset.episodes} | {type(g).__name__ for e in dataset.episodes for g in e.goals}),
        "start_position": [e.start_position for e in dataset.episodes],
        "start_rotation": [e.start_rotation for e in dataset.episodes],
        "geodesic_distance": [e.info["geodesic_distance"] for e in dataset.episodes],
        "image_goal_at": [ImageGoalSensor._get_pointnav_episode_image_goal(sensor, e) for e in dataset.episodes],
    })
    with gzip.open(target, "wt") as handle:
        handle.write(dataset.to_json())
print(json.dumps(report))
'''


HABITAT_SITE = Path(os.environ.get("AUTONAV_HABITAT_SITE", Path(__file__).resolve().parents[1] / ".venv" / "habitat-site"))
"""Where scripts/bootstrap.sh installs habitat-lab apart from the venv (its pins clash with ours)."""


@pytest.mark.skipif(importlib.util.find_spec("habitat") is None and not (HABITAT_SITE / "habitat").is_dir(),
                    reason="habitat-lab not installed (scripts/bootstrap.sh puts it in .venv/habitat-site; "
                           "see docs/interop.md)")
def test_habitat_lab_reader(tmp_path: Path, episodes: list[Episode]) -> None:
    files = {"autonav-z-up": tmp_path / "ours.json.gz", HABITAT_FRAME: tmp_path / "ours_habitat.json.gz"}
    for frame, path in files.items():
        save_episodes(path, episodes, generator={"split": "val"}, frame=frame)
    script = tmp_path / "reader.py"
    script.write_text(READER)
    args = [str(a) for path in files.values() for a in (path, path.with_name(f"back_{path.name}"))]
    site = [str(HABITAT_SITE)] if (HABITAT_SITE / "habitat").is_dir() else []
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*site, *(p for p in sys.path if p)])}
    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["version"].startswith("0.3.")
    for (frame, path), loaded in zip(files.items(), report["files"], strict=True):
        assert loaded["episodes"] == len(episodes)
        assert loaded["types"] == ["NavigationEpisode", "NavigationGoal"]
        convert = to_habitat_position if frame == HABITAT_FRAME else (lambda p: p)
        np.testing.assert_allclose(loaded["start_position"], [convert(e.start_position) for e in episodes], atol=1e-12)
        assert loaded["geodesic_distance"] == [e.info["geodesic_distance"] for e in episodes]
        # ImageNav-v0 renders its goal picture at goals[0].position, in the file's frame (float32).
        np.testing.assert_allclose(loaded["image_goal_at"], [convert(e.goals[0]["position"]) for e in episodes], atol=1e-5)
        assert_same_episodes(load_episodes(path.with_name(f"back_{path.name}")), episodes)  # ours -> habitat -> ours
