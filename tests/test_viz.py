"""Pictures: the top-down map is oriented north-up and drawn, files are written and not blank, and the
``autonav demo`` command writes its map, video and metrics."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from autonav.cli import main
from autonav.sim.occupancy import build_occupancy
from autonav.sim.scene import generate_scene
from autonav.viz import FREE, GOAL, START, WALL, MapCanvas, save_png, side_by_side, topdown_map, write_video


@pytest.fixture(scope="module")
def scene_and_grid():
    scene = generate_scene(80001)
    return scene, build_occupancy(scene, 0.05, 0.1)


def test_map_png_is_written_and_oriented(tmp_path: Path, scene_and_grid) -> None:
    scene, grid = scene_and_grid
    free = np.argwhere(grid.largest_component)
    start, goal = grid.cell_to_world(tuple(free[0])), grid.cell_to_world(tuple(free[-1]))  # lowest and highest y
    trajectory = [(start[0], start[1], 0.0), ((start[0] + goal[0]) / 2, (start[1] + goal[1]) / 2, 0.5)]
    image = topdown_map(grid, trajectory, start, goal, goal_radius=0.2, scene=scene)
    path = save_png(tmp_path / "maps" / "map.png", image)
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    assert back.shape == image.shape and back.std() > 10  # not blank
    colours = {tuple(c) for c in back.reshape(-1, 3)}
    assert FREE in colours and WALL in colours
    canvas = MapCanvas(grid, scene)
    (us, vs), (ug, vg) = canvas.to_px(start), canvas.to_px(goal)
    assert vs > vg  # north-up: the start (smallest y) is drawn lower than the goal
    assert tuple(back[vs, us]) == START and tuple(back[vg, ug]) == GOAL
    # A point on a wall is drawn as wall.
    wall = scene.walls[0]
    uw, vw = canvas.to_px((wall.x, wall.y))
    assert tuple(canvas.base[vw, uw]) == WALL


def test_video_and_strip_fallback(tmp_path: Path, scene_and_grid, monkeypatch: pytest.MonkeyPatch) -> None:
    scene, grid = scene_and_grid
    canvas = MapCanvas(grid, scene, size=120)
    frames = [side_by_side(np.full((32, 32, 3), 40 * k, np.uint8), canvas.draw()) for k in range(5)]
    video = write_video(tmp_path / "ep.mp4", frames, fps=5)
    assert video.is_file() and video.stat().st_size > 0

    class NoCodec:
        def __init__(self, *args, **kwargs) -> None: ...
        def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
            return False

    monkeypatch.setattr(cv2, "VideoWriter", NoCodec)
    strip = write_video(tmp_path / "ep2.mp4", frames, strip_frames=3)
    assert strip.name == "ep2_strip.png"
    assert cv2.imread(str(strip)).shape[1] == 3 * frames[0].shape[1]


def test_demo_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--split", "val", "--seed", "0", "--band", "easy", "--size", "48"]) == 0
    printed = capsys.readouterr().out
    assert "success 1" in printed and "spl" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["success"] and 0.8 < metrics["spl"] <= 1.0
    assert cv2.imread(str(out / "map.png")).std() > 10
    assert (out / "episode.mp4").is_file() or (out / "episode_strip.png").is_file()
    assert main(["demo", "--out", str(out), "--episodes", str(out / "episode.json.gz"), "--episode-id", "nope"]) == 2
    assert "no episode with id nope" in capsys.readouterr().err
