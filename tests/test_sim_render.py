import math

import numpy as np
import pytest

from autonav.sim.agent import AgentState
from autonav.sim.layouts import single_room
from autonav.sim.normals import normals_from_depth
from autonav.sim.renderer import SceneRenderer
from autonav.sim.simulator import SimConfig, Simulator


@pytest.fixture(scope="module")
def wide_view():
    """128 x 64 view from (1, 3) facing +x in a 6 x 6 room: far wall 4.95 m ahead, side walls 2.95 m aside."""
    r = SceneRenderer(single_room(6.0, 6.0), width=128, height=64, hfov_deg=90.0)
    frame = r.render(AgentState(1.0, 3.0, 0.0), camera_height=1.25)
    yield r, frame
    r.close()


def test_depth_is_metric_z_depth_with_horizontal_fov(wide_view):
    _, frame = wide_view
    assert frame.rgb.shape == (64, 128, 3) and frame.depth.shape == (64, 128)
    w = 128
    row = frame.depth[31:33].mean(axis=0)
    for c in range(w):
        ratio = abs((c + 0.5 - w / 2) / (w / 2))  # tan of the ray angle with hfov = 90 degrees
        expected = min(4.95, 2.95 / ratio) if ratio > 0 else 4.95
        if abs(expected * ratio - 2.95) < 0.15 and expected < 4.95 + 1e-6 and ratio > 0.5:
            continue  # the pixel straddles the corner
        assert abs(row[c] - expected) < 0.02 * expected, (c, row[c], expected)


def test_depth_is_clipped_at_far():
    r = SceneRenderer(single_room(14.0, 4.0), width=16, height=16, near=0.05, far=3.0)
    d = r.render(AgentState(1.0, 2.0, 0.0)).depth
    r.close()
    assert d.max() <= 3.0 + 1e-6 and math.isclose(float(d[8, 8]), 3.0, rel_tol=1e-3)


def test_normals_of_wall_floor_and_ceiling_point_the_right_way(wide_view):
    _, frame = wide_view
    n = normals_from_depth(frame.depth, 90.0)
    assert n.shape == (64, 128, 3) and n.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-4)
    wall = n[28:36, 56:72].reshape(-1, 3)  # far wall, faced head-on
    assert (wall @ np.array([0, 0, -1.0]) > 0.99).all()
    floor = n[60:64, 56:72].reshape(-1, 3)  # camera frame y points down, floor normal points up
    assert (floor @ np.array([0, -1.0, 0]) > 0.98).all()
    ceiling = n[0:4, 56:72].reshape(-1, 3)
    assert (ceiling @ np.array([0, 1.0, 0]) > 0.98).all()


def test_normals_of_an_analytic_tilted_plane():
    # Plane z = 2 + 0.5 x in camera coordinates, hfov 60: depth z = 2 / (1 - 0.5 u) with u = x / z.
    h, w, hfov = 40, 50, 60.0
    f = (w / 2) / math.tan(math.radians(hfov) / 2)
    u = (np.arange(w) + 0.5 - w / 2) / f
    depth = np.repeat((2.0 / (1.0 - 0.5 * u))[None, :], h, axis=0).astype(np.float32)
    n = normals_from_depth(depth, hfov)
    expected = np.array([0.5, 0.0, -1.0]) / math.sqrt(1.25)
    assert (n.reshape(-1, 3) @ expected > 0.999).all()


def test_panorama_has_four_views_and_front_matches_render():
    sim = Simulator(single_room(6.0, 6.0), SimConfig(width=32, height=32))
    sim.set_state(AgentState(2.0, 3.0, 0.3))
    pano = sim.render_panorama()
    front = sim.render()
    assert pano.rgb.shape == (4, 32, 32, 3) and pano.depth.shape == (4, 32, 32)
    np.testing.assert_array_equal(pano.rgb[0], front.rgb)
    # Facing +x from x = 2 the wall is 3.95 m away; behind (+180 degrees) it is 1.95 m away.
    assert pano.depth[0, 16, 16] > pano.depth[2, 16, 16] + 1.5
    sim.close()


def test_config_rejects_oversized_images():
    with pytest.raises(ValueError, match="width"):
        SimConfig(width=512)
