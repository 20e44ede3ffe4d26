"""Multi-goal expert demonstrations (supplement §5.2): goals reached with STOP exactly at goal switches,
no reset between goals, goal pictures rendered at the goal pose, seeded, resumable, provenance checked."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from autonav.config import from_dict
from autonav.data.shards import FrameShards
from autonav.envs import ImageNavConfig, ImageNavEnv
from autonav.envs.imagenav import IMAGEGOAL_DEPTH_KEY, IMAGEGOAL_KEY
from autonav.episodes import BANDS, Episode, yaw_to_quaternion
from autonav.errors import ConfigError
from autonav.sim.agent import Action, AgentState
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import scene_id, scene_seeds
from autonav.topological.demos import (
    MultiGoalDemoConfig,
    MultiGoalDemoSet,
    collect_multigoal_demos,
    load_multigoal_demos,
    sample_next_goal,
)

TINY = SimConfig(width=16, height=16)
CONFIG = MultiGoalDemoConfig(demos=2, scenes=2, goals_per_demo=2, bands=["easy"], demos_per_shard=1, workers=1,
                             seed=3)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mg") / "demos"
    collect_multigoal_demos(CONFIG, TINY, out, progress=False)
    return out


@pytest.fixture(scope="module")
def demos(store: Path) -> MultiGoalDemoSet:
    return load_multigoal_demos(store)


def _arrays(root: Path) -> dict[str, np.ndarray]:
    out = {}
    for f in sorted(root.glob("*.npz")):
        with np.load(f) as npz:
            out.update({f"{f.name}/{k}": npz[k] for k in npz.files})
    return out


def test_expert_reaches_each_goal_and_stops_exactly_at_switches(demos: MultiGoalDemoSet) -> None:
    assert len(demos) == 2 and [d.demo_id for d in demos] == [0, 1]
    assert len(set(demos.scenes.tolist())) == 2
    for demo in demos:
        T, G = len(demo), demo.num_goals
        assert G == 2 and demo.reached.all() and int(demo.goal_steps.sum()) == T
        gi = demo.goal_index.numpy()
        assert gi[0] == 0 and gi[-1] == G - 1 and set(np.diff(gi).tolist()) <= {0, 1}
        last_of_goal = np.append(np.diff(gi) != 0, True)
        stop = demo.actions.numpy() == int(Action.STOP)
        np.testing.assert_array_equal(stop, last_of_goal)  # STOP labels exactly at goal switches
        assert (demo.executed.numpy()[stop] == int(Action.STOP)).all()  # STOP is never perturbed
        assert (demo.geodesic[stop] <= CONFIG.success_distance).all()
        assert (demo.geodesic[stop] < CONFIG.stop_distance).all()
        assert (demo.labels.numpy()[stop, int(Action.STOP)] == 1.0).all()
        assert (demo.executed.numpy()[~stop] < 3).all()
        lo, hi = BANDS["easy"]
        # Goals are drawn on the start's field; the expert's field agrees up to the grid's error.
        assert ((demo.start_geodesic > lo - 0.15) & (demo.start_geodesic < hi + 0.15)).all()
        assert demo.bands == ("easy", "easy")


def test_pose_continuity_across_goals(demos: MultiGoalDemoSet) -> None:
    for demo in demos:
        sim = Simulator(demo.scene, TINY)
        poses = demo.poses
        for t in range(len(demo) - 1):
            a = int(demo.executed[t])
            if a == Action.STOP:
                expected = poses[t]  # the next goal starts where the agent stopped: no reset
            else:
                s, _ = sim.peek(AgentState(*poses[t]), a)
                expected = np.array([s.x, s.y, s.yaw])
            np.testing.assert_allclose(poses[t + 1], expected, atol=1e-9)
        switches = np.flatnonzero(np.diff(demo.goal_index.numpy()) != 0)
        np.testing.assert_array_equal(demo.start_poses[1:], poses[switches])
        np.testing.assert_array_equal(demo.start_poses[0], poses[0])
        # The view of the first step of a goal is the STOP view of the previous one.
        np.testing.assert_array_equal(demo.rgb[switches + 1], demo.rgb[switches])
        sim.close()


def test_observations_and_goal_pictures_match_renders(demos: MultiGoalDemoSet) -> None:
    demo = demos[0]
    sim = Simulator(demo.scene, TINY)
    for t in (0, len(demo) - 1):
        frame = sim.render_at(AgentState(*demo.poses[t]))
        np.testing.assert_array_equal(demo.rgb[t], frame.rgb)
        np.testing.assert_array_equal(demo.depth[t][..., 0], np.clip(frame.depth / TINY.far, 0, 1).astype(np.float16))
    for g in range(demo.num_goals):
        frame = sim.render_at(AgentState(*demo.goal_poses[g]))
        np.testing.assert_array_equal(demo.goal_rgb[g], frame.rgb)
        np.testing.assert_array_equal(demo.goal_depth[g][..., 0],
                                      np.clip(frame.depth / TINY.far, 0, 1).astype(np.float16))
    sim.close()
    # ... and they are what ImageNav with goal_depth observes for the same goal.
    gx, gy, gyaw = demo.goal_poses[1]
    sx, sy, syaw = demo.start_poses[1]
    episode = Episode("mg", scene_id(demo.scene), [sx, sy, 0.0], yaw_to_quaternion(syaw),
                      [{"position": [gx, gy, 0.0]}], {}, {"position": [gx, gy, 0.0], "rotation": yaw_to_quaternion(gyaw)})
    env = ImageNavEnv(ImageNavConfig(sim=TINY, goal_depth=True), "train", [episode])
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs[IMAGEGOAL_KEY], demo.goal_rgb[1])
    np.testing.assert_array_equal(obs[IMAGEGOAL_DEPTH_KEY].astype(np.float16), demo.goal_depth[1])
    t = int(np.flatnonzero(demo.goal_index.numpy() == 1)[0])
    np.testing.assert_array_equal(obs["rgb"], demo.rgb[t])
    env.close()
    # Encoder tensors follow observations_to_image: RGB / 255 then depth.
    frames, goals = demo.frames, demo.goal_frames
    assert frames.shape == (len(demo), 4, 16, 16) and goals.shape == (2, 4, 16, 16)
    assert frames.dtype == goals.dtype == torch.float32
    np.testing.assert_allclose(frames[0, :3].numpy(), demo.rgb[0].transpose(2, 0, 1) / 255.0, atol=1e-6)
    np.testing.assert_array_equal(goals[1, 3].numpy(), demo.goal_depth[1][..., 0].astype(np.float32))


def _assert_same_demos(a: MultiGoalDemoSet, b: MultiGoalDemoSet) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for f in dataclasses.fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            if isinstance(u, torch.Tensor):
                assert torch.equal(u, v), f.name
            else:
                np.testing.assert_array_equal(u, v, err_msg=f.name)


def test_same_seed_same_data_whatever_the_shard_layout(demos: MultiGoalDemoSet, tmp_path: Path) -> None:
    # Workers run whole shards, and a demonstration depends only on (seed, demo id) and its scene, so
    # one shard of two demos must equal two shards of one (the parallel path is timed, not unit-tested).
    shards = collect_multigoal_demos(dataclasses.replace(CONFIG, demos_per_shard=2), TINY, tmp_path / "one",
                                     progress=False)
    assert shards.num_shards == 1
    _assert_same_demos(load_multigoal_demos(shards.root), demos)


def test_resume_continues_without_duplicating(store: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    shutil.copytree(store, again)
    # Interrupt: drop the second shard and mark the index incomplete, then resume.
    kept = (again / "shard_00000.npz").stat().st_mtime_ns
    (again / "shard_00001.npz").unlink()
    index = json.loads((again / "index.json").read_text())
    index["complete"] = False
    (again / "index.json").write_text(json.dumps(index))
    with pytest.raises(ConfigError, match="resume=True"):
        collect_multigoal_demos(CONFIG, TINY, again, progress=False)
    with pytest.raises(ConfigError, match="not complete|incomplete"):
        load_multigoal_demos(again)
    shards = collect_multigoal_demos(CONFIG, TINY, again, resume=True, progress=False)
    assert (again / "shard_00000.npz").stat().st_mtime_ns == kept  # the finished shard was not redone
    first, resumed = _arrays(store), _arrays(again)
    assert first.keys() == resumed.keys()
    for k in first:
        np.testing.assert_array_equal(first[k], resumed[k], err_msg=k)
    assert [d.demo_id for d in load_multigoal_demos(again)] == [0, 1]  # nothing duplicated
    assert shards.num_frames == FrameShards(store).num_frames
    # A complete store resumes to itself.
    assert collect_multigoal_demos(CONFIG, TINY, again, resume=True, progress=False).num_frames == shards.num_frames


def test_resume_with_other_settings_names_the_field(store: Path) -> None:
    with pytest.raises(ConfigError, match="action_noise"):
        collect_multigoal_demos(dataclasses.replace(CONFIG, action_noise=0.2), TINY, store, resume=True)
    with pytest.raises(ConfigError, match="sim.width"):
        collect_multigoal_demos(CONFIG, dataclasses.replace(TINY, width=24), store, resume=True)
    # workers do not change the data, so they may differ.
    collect_multigoal_demos(dataclasses.replace(CONFIG, workers=3), TINY, store, resume=True, progress=False)


def test_other_seed_other_data(demos: MultiGoalDemoSet, tmp_path: Path) -> None:
    cfg = dataclasses.replace(CONFIG, demos=1, scenes=1, goals_per_demo=1, seed=4)
    other = load_multigoal_demos(collect_multigoal_demos(cfg, TINY, tmp_path / "o", progress=False).root)
    assert not np.array_equal(other[0].poses[0], demos[0].poses[0])


def test_split_by_demo(demos: MultiGoalDemoSet) -> None:
    train, val = demos.split(0.5, seed=0)
    assert len(train) == len(val) == 1
    assert {d.demo_id for d in train} | {d.demo_id for d in val} == {0, 1}
    again = demos.split(0.5, seed=0)
    assert [d.demo_id for d in again[1]] == [d.demo_id for d in val]
    with pytest.raises(ConfigError, match="val_fraction"):
        demos.split(1.0, seed=0)


def test_next_goal_in_band() -> None:
    sim = Simulator(scene_seeds("train", 1)[0], TINY)
    rng = np.random.default_rng(0)
    xy = sim.sample_navigable_point(rng)
    for band in ("easy", "medium"):
        goal, got = sample_next_goal(sim, xy, rng, [band])
        lo, hi = BANDS[band]
        assert got == band and lo - 0.15 < sim.geodesic_distance(xy, goal) < hi + 0.15
        assert sim.grid.largest_component[sim.grid.world_to_cell(goal)]


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="stop_distance"):
        MultiGoalDemoConfig(stop_distance=1.5)
    with pytest.raises(ValueError, match="bands"):
        MultiGoalDemoConfig(bands=["far"])
    with pytest.raises(ConfigError, match="goals_per_demo"):
        from_dict(MultiGoalDemoConfig, {"goals_per_demo": 0})
    with pytest.raises(ConfigError, match="panorama"):
        collect_multigoal_demos(MultiGoalDemoConfig(panorama=True), SimConfig(hfov=70.0), "/nonexistent/x")
