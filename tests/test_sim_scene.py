import math

import numpy as np
import pytest

from autonav.sim.agent import AgentState
from autonav.sim.occupancy import build_occupancy
from autonav.sim.scene import DOOR_KEEPOUT, generate_scene
from autonav.sim.simulator import SimConfig, Simulator

SEEDS = list(range(12)) + [80000, 90000, 99999]


def test_same_seed_same_spec_different_seed_differs():
    assert generate_scene(7) == generate_scene(7)
    assert generate_scene(7) != generate_scene(8)
    assert hash(generate_scene(3)) == hash(generate_scene(3))


@pytest.mark.parametrize("seed", SEEDS)
def test_generated_scene_layout(seed):
    scene = generate_scene(seed)
    x0, y0, x1, y1 = scene.bounds
    assert 6.0 <= x1 - x0 <= 15.0 and 6.0 <= y1 - y0 <= 15.0
    assert len(scene.rooms) >= 3
    assert len(scene.doors) == len(scene.rooms) - 1
    assert len(scene.appearance) == len(scene.rooms)
    assert len(scene.boxes) + len(scene.cylinders) > 0
    # Free space is one connected region and every doorway is passable.
    grid = build_occupancy(scene, 0.05, 0.1)
    assert grid.num_components() == 1
    for door in scene.doors:
        assert grid.is_free((door.x, door.y))
        for obj in (*scene.boxes, *scene.cylinders):
            assert math.hypot(obj.x - door.x, obj.y - door.y) > DOOR_KEEPOUT
    # Rooms differ in appearance so an image-goal agent can tell them apart.
    walls = {a.wall for a in scene.appearance}
    assert len(walls) == len(scene.rooms)


def test_rooms_joined_by_doors_form_a_tree():
    scene = generate_scene(5)
    parent = list(range(len(scene.rooms)))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for door in scene.doors:
        a, b = door.rooms
        parent[find(a)] = find(b)
    assert len({find(i) for i in range(len(scene.rooms))}) == 1


def test_rendering_is_deterministic_and_seed_dependent():
    cfg = SimConfig(width=32, height=24)
    frames = []
    for seed in (11, 11, 12):
        sim = Simulator(seed, cfg)
        x, y = sim.sample_navigable_point(np.random.default_rng(0))
        sim.set_state(AgentState(x, y, 0.7))
        frames.append(sim.render())
        sim.close()
    a, b, c = frames
    assert a.rgb.shape == (24, 32, 3) and a.rgb.dtype == np.uint8
    assert a.depth.shape == (24, 32) and a.depth.dtype == np.float32
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    assert not np.array_equal(a.rgb, c.rgb)


def test_sample_navigable_point_is_free_and_in_largest_component():
    sim = Simulator(3)
    rng = np.random.default_rng(1)
    for _ in range(50):
        xy = sim.sample_navigable_point(rng)
        i, j = sim.grid.world_to_cell(xy)
        assert sim.grid.largest_component[i, j]
