"""Short image-goal episodes (1-3 m by default): the start, the goal and the goal picture's heading.

Why not :func:`autonav.episodes.generate_episodes`: its shortest band (``easy``) starts at 1.5 m, and the
seed's robot drives to a goal in one room. These episodes carry no ``difficulty`` (they are in no band);
their files load with :func:`autonav.episodes.load_episodes` like any other (`autonav eval --episodes-file`).
"""

from __future__ import annotations

import math

import numpy as np

from autonav.episodes import Episode, scene_grid, scene_range, yaw_to_quaternion
from autonav.errors import EpisodeError
from autonav.sim.geodesic import distance_field, lookup
from autonav.sim.simulator import SimConfig

_GOAL_TRIES = 50


def short_episodes(split: str, num: int, seed: int, min_distance: float, max_distance: float,
                   episodes_per_scene: int, sim_config: SimConfig | None = None, scene_offset: int = 0,
                   prefix: str = "") -> list[Episode]:
    """``num`` episodes with a start-goal geodesic distance in ``[min_distance, max_distance)`` metres, over
    ``ceil(num / episodes_per_scene)`` scenes of ``split`` from its ``scene_offset``-th; deterministic in
    ``seed``. Start heading and goal-picture heading are uniform and independent."""
    if num < 1 or episodes_per_scene < 1:
        raise EpisodeError(f"short_episodes: expected num >= 1 and episodes_per_scene >= 1, got {num}, "
                           f"{episodes_per_scene}")
    from autonav.sim.splits import scene_id

    seeds = scene_range(split, scene_offset, math.ceil(num / episodes_per_scene))
    rng = np.random.default_rng(seed)
    episodes: list[Episode] = []
    per_scene = [num // len(seeds) + (1 if i < num % len(seeds) else 0) for i in range(len(seeds))]
    for scene, count in zip(seeds, per_scene):
        grid = scene_grid(scene, sim_config)
        navigable = grid.largest_component
        cells = np.argwhere(navigable)
        for _ in range(count):
            episodes.append(_one(grid, navigable, cells, rng, min_distance, max_distance,
                                 f"{prefix}{len(episodes)}", scene_id(scene)))
    return episodes


def _one(grid, navigable: np.ndarray, cells: np.ndarray, rng: np.random.Generator,  # noqa: ANN001 (OccupancyGrid)
         lo: float, hi: float, episode_id: str, scene: str) -> Episode:
    for _ in range(_GOAL_TRIES):
        goal = grid.cell_to_world(tuple(int(v) for v in cells[rng.integers(len(cells))]))
        field = distance_field(grid, goal)
        ring = np.argwhere(navigable & np.isfinite(field) & (field >= lo) & (field < hi))
        for _ in range(8 if len(ring) else 0):
            start = grid.cell_to_world(tuple(int(v) for v in ring[rng.integers(len(ring))]))
            geodesic = float(lookup(field, grid, start))
            if lo <= geodesic < hi:
                return Episode(
                    episode_id=episode_id, scene_id=scene, start_position=[start[0], start[1], 0.0],
                    start_rotation=yaw_to_quaternion(float(rng.uniform(-math.pi, math.pi))),
                    goals=[{"position": [goal[0], goal[1], 0.0]}],
                    info={"geodesic_distance": geodesic,
                          "euclidean_distance": math.hypot(goal[0] - start[0], goal[1] - start[1])},
                    goal_image_pose={"position": [goal[0], goal[1], 0.0],
                                     "rotation": yaw_to_quaternion(float(rng.uniform(-math.pi, math.pi)))})
    raise EpisodeError(f"{scene}: no start {lo}-{hi} m from a goal found in {_GOAL_TRIES} goals")


__all__ = ["short_episodes"]
