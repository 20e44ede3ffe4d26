import math

import numpy as np

from autonav.sim.geodesic import GeodesicCache, distance_field, lookup
from autonav.sim.layouts import single_room, two_rooms
from autonav.sim.occupancy import build_occupancy
from autonav.sim.simulator import Simulator

R = 0.1  # agent radius


def _around_jamb(start, goal, jamb_a, jamb_b, r=R):
    """Exact length of the shortest path from start to goal that wraps two jamb corners (discs of radius r).

    Both points lie below the jambs; the path is tangent -> arc -> straight over the wall -> arc -> tangent.
    """
    total = math.dist(jamb_a, jamb_b)
    for p, c, side in ((start, jamb_a, +1), (goal, jamb_b, -1)):
        d = math.dist(p, c)
        theta_p = math.atan2(p[1] - c[1], p[0] - c[0])
        tangent = theta_p - side * math.acos(r / d)  # tangent point angle on the upper side
        top = math.pi / 2
        total += math.sqrt(d * d - r * r) + r * abs(math.remainder(tangent - top, 2 * math.pi))
    return total


def test_distance_around_a_wall_with_one_gap_matches_the_exact_answer():
    # Wall at x = 3 (0.1 thick) with a 1 m gap at y in [2.5, 3.5]; start and goal on either side below it.
    grid = build_occupancy(two_rooms(door=True, door_y=3.0, door_width=1.0), 0.05, R)
    start, goal = (1.5, 1.0), (4.5, 1.0)
    exact = _around_jamb(start, goal, (2.95, 2.5), (3.05, 2.5))
    field = distance_field(grid, goal)
    d = lookup(field, grid, start)
    assert abs(d - exact) <= 0.013 * exact + 0.03, (d, exact)
    assert d > math.dist(start, goal) + 0.9  # really goes around, not through the wall


def test_unreachable_is_inf_and_reachable_side_is_finite():
    grid = build_occupancy(two_rooms(door=False), 0.05, R)
    assert grid.num_components() == 2
    field = distance_field(grid, (4.5, 1.0))
    assert math.isinf(lookup(field, grid, (1.5, 1.0)))
    assert math.isfinite(lookup(field, grid, (5.0, 3.0)))
    assert np.isinf(field[~grid.free]).all()


def test_open_room_distance_is_euclidean_within_grid_error():
    grid = build_occupancy(single_room(8.0, 8.0), 0.05, R)
    rng = np.random.default_rng(0)
    goal = (4.0, 4.0)
    field = distance_field(grid, goal)
    for _ in range(200):
        p = tuple(rng.uniform(0.3, 7.7, size=2))
        e = math.dist(p, goal)
        d = lookup(field, grid, p)
        assert e - 0.01 <= d <= 1.0135 * e + 0.01, (p, d, e)
    cache = GeodesicCache(grid)
    assert cache.distance(goal, goal) < 1e-9
    assert math.isclose(cache.distance((4.07, 4.0), goal), 0.07, abs_tol=1e-9)


def test_cache_reuses_fields_and_evicts_least_recent():
    grid = build_occupancy(single_room(4.0, 4.0), 0.05, R)
    cache = GeodesicCache(grid, maxsize=2)
    f1 = cache.field((1.0, 1.0))
    assert cache.field((1.0, 1.0)) is f1
    cache.field((2.0, 2.0))
    cache.field((3.0, 3.0))
    assert len(cache) == 2
    assert cache.field((1.0, 1.0)) is not f1
    assert math.isclose(cache.distance((1.0, 1.0), (3.0, 1.0)), 2.0, rel_tol=0.01)


def test_goal_inside_an_obstacle_is_snapped_to_free_space():
    sim = Simulator(single_room(4.0, 4.0))
    d = sim.geodesic_distance((2.0, 2.0), (0.01, 2.0))  # goal inside the wall skin
    assert math.isfinite(d) and 1.7 < d < 1.9
