"""Episode datasets in Habitat's PointNav format (JSON.gz), their validation and their generation.

A file is ``{"episodes": [...]}``; each episode has exactly the fields of habitat-lab's
``NavigationEpisode`` (so ``PointNavDatasetV1.from_json`` builds it unchanged), by default in autonav's
frame (metres, z up, yaw about +z, see docs/interfaces.md)::

    {"episode_id": "0", "scene_id": "procgen/00042",
     "start_position": [x, y, 0.0], "start_rotation": [0, 0, sin(yaw/2), cos(yaw/2)],
     "goals": [{"position": [x, y, 0.0]}],
     "info": {"geodesic_distance": 3.1, "euclidean_distance": 2.4, "difficulty": "medium",
              "goal_image_pose": {"position": [x, y, 0.0], "rotation": [0, 0, qz, qw]}}}

``goal_image_pose`` is where ImageNav renders the goal picture (the goal position with its own yaw);
PointNav ignores it, so one file serves both tasks. It lives under ``info`` because habitat-lab's
attrs classes refuse unknown keyword arguments; files written before that, with it at the top level,
still load here.

``save_episodes(..., frame=HABITAT_FRAME)`` (``autonav episodes --habitat-frame``) writes the poses in
Habitat's frame instead (y up, agent forward -z, quaternions ``[x, y, z, w]`` about +y) and marks the file
with ``"frame": "habitat-y-up"`` at the top level and in every episode's ``info`` (the top-level key does
not survive habitat-lab's ``to_json``, the per-episode one does). Reading converts back, so the rest of
autonav only ever sees its own frame. docs/interop.md says what loads where.

Generation follows Habitat's PointNav generator: difficulty bands by geodesic distance, goals are only
drawn where they are reachable from the start (the start is chosen on the goal's distance field), and
near-straight episodes (geodesic / Euclidean < 1.1) are rejected except for a configurable fraction.
"""

from __future__ import annotations

import copy
import gzip
import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from autonav.errors import EpisodeError
from autonav.utils.files import atomic_write_bytes

if TYPE_CHECKING:
    from autonav.sim.occupancy import OccupancyGrid
    from autonav.sim.simulator import SimConfig

#: Difficulty bands by start-to-goal geodesic distance, metres, ``[low, high)``.
BANDS: dict[str, tuple[float, float]] = {"easy": (1.5, 3.0), "medium": (3.0, 5.0), "hard": (5.0, 10.0)}
#: Episodes whose geodesic / Euclidean ratio is below this are "near-straight" (Habitat: 1.1).
MIN_GEODESIC_RATIO = 1.1
#: Fraction of near-straight episodes kept anyway (Habitat's ``_ratio_sample_rate``).
STRAIGHT_KEEP_FRACTION = 0.2
#: Start and goal closer than this (metres) are refused: the episode is over before it starts and SoftSPL's
#: ``d_0`` is 0 (undefined in Habitat; see :func:`autonav.metrics.soft_spl`).
MIN_START_GOAL_DISTANCE = 0.01
#: ``info`` may nest at most this deep; deeper JSON is refused before anything recurses into it.
MAX_INFO_DEPTH = 32

#: Pose frames of an episode file (the ``frame`` key); a file without one is in :data:`AUTONAV_FRAME`.
AUTONAV_FRAME = "autonav-z-up"
HABITAT_FRAME = "habitat-y-up"
FRAMES: tuple[str, ...] = (AUTONAV_FRAME, HABITAT_FRAME)
FRAME_KEY = "frame"
_SQRT_HALF = math.sqrt(0.5)


# --------------------------------------------------------------------------------------------------------
# Episode record and frame helpers


def yaw_to_quaternion(yaw: float) -> list[float]:
    """Quaternion ``[qx, qy, qz, qw]`` of a rotation by ``yaw`` radians about +z."""
    return [0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)]


def quaternion_to_yaw(q: Sequence[float]) -> float:
    """Yaw (radians, in ``(-pi, pi]``) of a rotation about +z given as ``[qx, qy, qz, qw]``."""
    return math.atan2(2.0 * q[2] * q[3], q[3] * q[3] - q[2] * q[2])


def to_habitat_position(p: Sequence[float]) -> list[float]:
    """autonav ``[x, y, z]`` (z up) -> Habitat ``[x, z, -y]`` (y up); the rotation taking +z to +y."""
    return [float(p[0]), float(p[2]), -float(p[1])]


def from_habitat_position(p: Sequence[float]) -> list[float]:
    """Inverse of :func:`to_habitat_position`."""
    return [float(p[0]), -float(p[2]), float(p[1])]


def to_habitat_rotation(q: Sequence[float]) -> list[float]:
    """Yaw quaternion about +z (heading ``yaw`` from +x) -> Habitat's ``[x, y, z, w]`` about +y.

    A Habitat agent with the identity rotation looks along -z, which is autonav's +y (yaw pi/2), so the
    Habitat angle is ``yaw - pi/2``: the half-angle rotated by -pi/4. Done on the components, not through
    the angle, so the sign of the quaternion and the round trip survive (exact up to rounding).
    """
    qz, qw = float(q[2]), float(q[3])
    return [0.0, _SQRT_HALF * (qz - qw), 0.0, _SQRT_HALF * (qw + qz)]


def from_habitat_rotation(q: Sequence[float]) -> list[float]:
    """Inverse of :func:`to_habitat_rotation`: Habitat ``[0, qy, 0, qw]`` -> autonav ``[0, 0, qz, qw]``."""
    hy, hw = float(q[1]), float(q[3])
    return [0.0, 0.0, _SQRT_HALF * (hy + hw), _SQRT_HALF * (hw - hy)]


@dataclass
class Episode:
    """One navigation episode, Habitat's fields in autonav's frame (z up)."""

    episode_id: str
    scene_id: str
    start_position: list[float]
    """``[x, y, z]`` with ``z = 0``."""
    start_rotation: list[float]
    """Quaternion ``[qx, qy, qz, qw]`` about +z."""
    goals: list[dict[str, list[float]]]
    """``[{"position": [x, y, z]}]``; the first goal is the target."""
    info: dict[str, Any] = field(default_factory=dict)
    """``geodesic_distance``, ``euclidean_distance`` (metres) and ``difficulty`` (band name)."""
    goal_image_pose: dict[str, list[float]] | None = None
    """ImageNav only: ``{"position", "rotation"}`` of the camera that takes the goal picture (a file keeps it
    under ``info``, where habitat-lab's reader accepts it)."""

    @property
    def start_xy(self) -> tuple[float, float]:
        return float(self.start_position[0]), float(self.start_position[1])

    @property
    def start_yaw(self) -> float:
        return quaternion_to_yaw(self.start_rotation)

    @property
    def goal_xy(self) -> tuple[float, float]:
        pos = self.goals[0]["position"]
        return float(pos[0]), float(pos[1])

    @property
    def goal_image_yaw(self) -> float:
        """Yaw of the goal picture; episodes without a ``goal_image_pose`` look along the start heading."""
        if self.goal_image_pose is None:
            return self.start_yaw
        return quaternion_to_yaw(self.goal_image_pose["rotation"])

    def to_dict(self, frame: str = AUTONAV_FRAME) -> dict[str, Any]:
        """JSON record with only ``NavigationEpisode``'s fields: ``goal_image_pose`` (when present) goes into
        ``info``, and with ``frame=HABITAT_FRAME`` the poses are Habitat's and ``info.frame`` says so."""
        if frame not in FRAMES:
            raise ValueError(f"frame: expected one of {', '.join(FRAMES)}, got {frame!r}")
        habitat = frame == HABITAT_FRAME
        position = to_habitat_position if habitat else (lambda p: [float(v) for v in p])
        rotation = to_habitat_rotation if habitat else (lambda q: [float(v) for v in q])
        info = {k: v for k, v in self.info.items() if k not in ("goal_image_pose", FRAME_KEY)}
        if self.goal_image_pose is not None:
            info["goal_image_pose"] = {"position": position(self.goal_image_pose["position"]),
                                       "rotation": rotation(self.goal_image_pose["rotation"])}
        if habitat:
            info[FRAME_KEY] = HABITAT_FRAME
        return {
            "episode_id": self.episode_id,
            "scene_id": self.scene_id,
            "start_position": position(self.start_position),
            "start_rotation": rotation(self.start_rotation),
            "goals": [{"position": position(goal["position"])} for goal in self.goals],
            "info": copy.deepcopy(info),
        }


# --------------------------------------------------------------------------------------------------------
# Files


def save_episodes(
    path: str | Path,
    episodes: Sequence[Episode],
    generator: dict[str, Any] | None = None,
    frame: str = AUTONAV_FRAME,
) -> None:
    """Write ``{"episodes": [...]}`` as gzip-compressed JSON, atomically (a crash leaves no torn file).

    A generated set passes ``generator`` (split, seed, scene offset, ...): the file then also records it and
    ``scenes``, the scene ids it uses in order, so that a held-out set can be checked against the scenes
    an agent was trained or validated on. ``frame=HABITAT_FRAME`` writes Habitat's y-up poses and a
    top-level ``frame`` key. Readers of Habitat's format ignore these top-level keys.
    """
    path = Path(path)
    document: dict[str, Any] = {"episodes": [ep.to_dict(frame) for ep in episodes]}
    if frame != AUTONAV_FRAME:
        document[FRAME_KEY] = frame
    if generator is not None:
        document.update(scenes=scene_ids_of(episodes), generator=generator)
    atomic_write_bytes(path, gzip.compress(json.dumps(document).encode(), mtime=0))


def scene_ids_of(episodes: Iterable[Episode]) -> list[str]:
    """The distinct scene ids of ``episodes`` in order of first use."""
    return list(dict.fromkeys(ep.scene_id for ep in episodes))


def load_episodes(
    path: str | Path, sim_config: SimConfig | None = None, check_poses: bool = True
) -> list[Episode]:
    """Read and validate an episode file, in autonav's frame whatever frame the file is in.

    Every problem raises :class:`EpisodeError` with one line naming the file and the episode id: an
    unreadable, malformed or too deeply nested file, a missing or mistyped field, an unknown scene id or
    difficulty band, a start on the goal, and (with ``check_poses``) a start or goal inside an obstacle of
    the scene's occupancy grid (built with ``sim_config``'s resolution and agent radius, the simulator
    defaults if omitted).
    """
    path = Path(path)
    if not path.is_file():
        raise EpisodeError(f"{path}: episode file not found")
    try:
        with gzip.open(path, "rt") as handle:
            data = json.load(handle)
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise EpisodeError(f"{path}: not a gzip-compressed JSON episode file ({type(err).__name__})") from None
    except RecursionError:  # json's parser recurses once per nesting level
        raise EpisodeError(f"{path}: JSON nested too deeply to be an episode file") from None
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise EpisodeError(f'{path}: expected {{"episodes": [...]}} at the top level')
    if not data["episodes"]:
        raise EpisodeError(f"{path}: holds no episodes (the episode list is empty)")
    try:
        frame = _frame_of(data.get(FRAME_KEY, AUTONAV_FRAME), f"'{FRAME_KEY}'")
        episodes = [episode_from_dict(record, where=f"episode #{i}", frame=frame)
                    for i, record in enumerate(data["episodes"])]
        validate_episodes(episodes, sim_config=sim_config, check_poses=check_poses)
    except EpisodeError as err:
        raise EpisodeError(f"{path}: {err}") from None
    return episodes


def episode_from_dict(record: Any, where: str = "episode", frame: str = AUTONAV_FRAME) -> Episode:
    """Build an :class:`Episode` (autonav's frame) from one JSON record, checking fields, types and lengths.

    ``frame`` is the file's; an ``info.frame`` in the record overrides it (it survives habitat-lab's
    ``to_json``, which drops top-level keys). ``goal_image_pose`` is read from ``info`` or, in files
    written before it moved there, from the top level.
    """
    if not isinstance(record, dict):
        raise EpisodeError(f"{where}: expected a mapping, got {type(record).__name__}")
    eid = record.get("episode_id")
    if isinstance(eid, (str, int)) and not isinstance(eid, bool):
        where = f"episode {eid}"
    for key in ("episode_id", "scene_id", "start_position", "start_rotation", "goals"):
        if key not in record:
            raise EpisodeError(f"{where}: missing field '{key}'")
    if not isinstance(record["episode_id"], (str, int)) or isinstance(record["episode_id"], bool):
        raise EpisodeError(f"{where}: 'episode_id' must be a string")
    if not isinstance(record["scene_id"], str):
        raise EpisodeError(f"{where}: 'scene_id' must be a string")
    info = record.get("info")
    if info is None:  # habitat-lab writes "info": null for an episode without one
        info = {}
    if not isinstance(info, dict):
        raise EpisodeError(f"{where}: 'info' must be a mapping")
    _check_depth(info, MAX_INFO_DEPTH, f"{where}: 'info'")
    if FRAME_KEY in info:
        frame = _frame_of(info[FRAME_KEY], f"{where}: info.{FRAME_KEY}")
    pose_of = _PoseReader(frame, where)
    start = pose_of.position(record["start_position"], "'start_position'")
    rotation = pose_of.rotation(record["start_rotation"], "'start_rotation'")
    goals = record["goals"]
    if not isinstance(goals, list) or not goals:
        raise EpisodeError(f"{where}: 'goals' must be a non-empty list of {{\"position\": [x, y, z]}}")
    parsed_goals = []
    for k, goal in enumerate(goals):
        if not isinstance(goal, dict) or "position" not in goal:
            raise EpisodeError(f"{where}: goals[{k}] must have a 'position'")
        parsed_goals.append({"position": pose_of.position(goal["position"], f"goals[{k}].position")})
    if math.dist(start[:2], parsed_goals[0]["position"][:2]) < MIN_START_GOAL_DISTANCE:
        raise EpisodeError(f"{where}: the start is on the goal (closer than {MIN_START_GOAL_DISTANCE} m); "
                           "an episode needs a start away from its goal")
    _check_info(info, where)
    pose = info.get("goal_image_pose", record.get("goal_image_pose"))
    label = "info.goal_image_pose" if "goal_image_pose" in info else "'goal_image_pose'"
    parsed_pose = None
    if pose is not None:
        if not isinstance(pose, dict) or "position" not in pose or "rotation" not in pose:
            raise EpisodeError(f"{where}: {label} must have 'position' and 'rotation'")
        parsed_pose = {
            "position": pose_of.position(pose["position"], f"{label}.position"),
            "rotation": pose_of.rotation(pose["rotation"], f"{label}.rotation"),
        }
    return Episode(
        episode_id=str(record["episode_id"]),
        scene_id=record["scene_id"],
        start_position=start,
        start_rotation=rotation,
        goals=parsed_goals,
        info={k: v for k, v in info.items() if k not in ("goal_image_pose", FRAME_KEY)},
        goal_image_pose=parsed_pose,
    )


class _PoseReader:
    """Positions and yaw quaternions of one record, checked in ``frame`` and returned in autonav's."""

    def __init__(self, frame: str, where: str) -> None:
        self.habitat = frame == HABITAT_FRAME
        self.where = where

    def position(self, value: Any, field_name: str) -> list[float]:
        p = _vector(value, 3, f"{self.where}: {field_name}")
        return from_habitat_position(p) if self.habitat else p

    def rotation(self, value: Any, field_name: str) -> list[float]:
        q = _vector(value, 4, f"{self.where}: {field_name}")
        _check_yaw_quaternion(q, f"{self.where}: {field_name}", axis=1 if self.habitat else 2)
        return from_habitat_rotation(q) if self.habitat else q


def _frame_of(value: Any, where: str) -> str:
    if value not in FRAMES:
        raise EpisodeError(f"{where}: unknown frame {value!r} (known: {', '.join(FRAMES)})")
    return str(value)


def _check_info(info: dict[str, Any], where: str) -> None:
    """The ``info`` keys autonav reads: a known band, non-negative finite distances."""
    if "difficulty" in info and info["difficulty"] not in BANDS:
        raise EpisodeError(f"{where}: info.difficulty {info['difficulty']!r} is not a band "
                           f"(known: {', '.join(BANDS)})")
    for key in ("geodesic_distance", "euclidean_distance"):
        value = info.get(key)
        if value is not None and not (
            isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0
        ):
            raise EpisodeError(f"{where}: info.{key} must be a non-negative finite number, got {value!r}")


def _check_depth(value: Any, limit: int, where: str) -> None:
    """Refuse JSON nested deeper than ``limit`` (iteratively, so the check itself cannot overflow the stack)."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if depth > limit:
            raise EpisodeError(f"{where}: nested deeper than {limit} levels")
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else ()
        stack.extend((child, depth + 1) for child in children if isinstance(child, (dict, list)))


def validate_episodes(
    episodes: Sequence[Episode], sim_config: SimConfig | None = None, check_poses: bool = True
) -> None:
    """Check scene ids, unique episode ids and (optionally) that starts and goals are on free space."""
    from autonav.sim.splits import parse_scene_id

    seen: set[str] = set()
    for ep in episodes:
        if ep.episode_id in seen:
            raise EpisodeError(f"episode {ep.episode_id}: duplicate episode_id")
        seen.add(ep.episode_id)
        try:
            parse_scene_id(ep.scene_id)
        except EpisodeError as err:
            raise EpisodeError(f"episode {ep.episode_id}: {err}") from None
    if not check_poses:
        return
    grids: dict[str, OccupancyGrid] = {}
    for ep in episodes:
        if ep.scene_id not in grids:
            grids[ep.scene_id] = scene_grid(parse_scene_id(ep.scene_id), sim_config)
        grid = grids[ep.scene_id]
        for what, xy in (("start position", ep.start_xy), ("goal position", ep.goal_xy)):
            if not _grid_is_free(grid, xy):
                raise EpisodeError(
                    f"episode {ep.episode_id}: {what} ({xy[0]:.2f}, {xy[1]:.2f}) is inside an obstacle "
                    f"or outside scene {ep.scene_id}"
                )


def _vector(value: Any, length: int, where: str) -> list[float]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != length
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise EpisodeError(f"{where}: expected a list of {length} finite numbers, got {value!r}")
    return [float(v) for v in value]


def _check_yaw_quaternion(q: Sequence[float], where: str, axis: int = 2) -> None:
    """A unit quaternion about the vertical axis: +z (``axis=2``, autonav) or +y (``axis=1``, Habitat)."""
    norm = math.sqrt(sum(v * v for v in q))
    others = [i for i in range(3) if i != axis]
    if abs(norm - 1.0) <= 1e-3 and all(abs(q[i]) <= 1e-3 for i in others):
        return
    if axis == 2:
        hint = ""
        if abs(norm - 1.0) <= 1e-3 and abs(q[0]) <= 1e-3 and abs(q[2]) <= 1e-3:
            hint = f" (this one is about +y: a Habitat y-up file needs \"{FRAME_KEY}\": \"{HABITAT_FRAME}\")"
        raise EpisodeError(f"{where}: expected a unit quaternion about +z [0, 0, qz, qw], got {list(q)}{hint}")
    raise EpisodeError(f"{where}: expected a unit quaternion about +y [0, qy, 0, qw] (Habitat's y-up frame), "
                       f"got {list(q)}")


# --------------------------------------------------------------------------------------------------------
# Geometry helpers shared with the environments


def scene_grid(scene_seed: int, sim_config: SimConfig | None = None) -> OccupancyGrid:
    """Occupancy grid of a scene exactly as the :class:`~autonav.sim.simulator.Simulator` builds it,
    without starting a renderer (validation and generation need geometry only)."""
    from autonav.sim.occupancy import build_occupancy
    from autonav.sim.scene import generate_scene
    from autonav.sim.simulator import SimConfig

    cfg = sim_config if sim_config is not None else SimConfig()
    return build_occupancy(generate_scene(scene_seed), cfg.grid_resolution, cfg.agent_radius)


def _grid_is_free(grid: OccupancyGrid, xy: Sequence[float]) -> bool:
    try:
        return bool(grid.is_free((float(xy[0]), float(xy[1]))))
    except (IndexError, ValueError):  # outside the grid
        return False


def _navigable(grid: OccupancyGrid) -> np.ndarray:
    """Cells where episodes may start and end: the largest connected free region."""
    mask = getattr(grid, "largest_component", None)
    return np.asarray(grid.free if mask is None else mask, dtype=bool)


def _cell_xy(grid: OccupancyGrid, cell: Sequence[int]) -> tuple[float, float]:
    xy = grid.cell_to_world((int(cell[0]), int(cell[1])))
    return float(xy[0]), float(xy[1])


def parse_bands(bands: str | Iterable[str]) -> list[str]:
    """``"easy,hard"`` or a list of names → validated band names (``EpisodeError`` on an unknown one)."""
    names = [b.strip() for b in bands.split(",")] if isinstance(bands, str) else [str(b) for b in bands]
    names = [b for b in names if b]
    if not names:
        raise EpisodeError(f"bands: expected at least one of {', '.join(BANDS)}")
    for name in names:
        if name not in BANDS:
            raise EpisodeError(f"bands: unknown difficulty band '{name}' (known: {', '.join(BANDS)})")
    return names


def sample_episode(
    grid: OccupancyGrid,
    distance_field: Callable[[tuple[float, float]], np.ndarray],
    rng: np.random.Generator,
    band: str,
    episode_id: str,
    scene_id: str,
    min_ratio: float = MIN_GEODESIC_RATIO,
    straight_keep_fraction: float = STRAIGHT_KEEP_FRACTION,
    max_goal_tries: int = 20,
    starts_per_goal: int = 8,
) -> Episode | None:
    """Draw one episode of difficulty ``band`` in one scene; None only if the scene cannot hold the band.

    The goal is a random cell of the largest free region; the start is drawn among the cells whose
    geodesic distance to the goal lies in the band, read from the goal's distance field, so the goal is
    reachable by construction and one field serves several start candidates. ``distance_field(goal_xy)``
    is the simulator's (cached) field in metres with ``inf`` where unreachable.

    Near-straight episodes: Habitat rejects a near-straight *candidate* with probability 0.8, which in
    open scenes still leaves most of the set near-straight. Here the coin is tossed once per *episode*:
    with probability ``straight_keep_fraction`` any ratio is accepted, otherwise the episode must have
    geodesic / Euclidean >= ``min_ratio``; so the fraction is a bound on the data set's composition (save
    in a scene with no bent path in the band at all, where the least straight one is taken).

    ``max_goal_tries`` goals with ``starts_per_goal`` starts each come first (what every seed drew before, so
    those episodes are unchanged). In an open room nearly every short pair is near-straight and all of
    them can miss; :func:`_thorough_draw` then searches all in-band starts of goals that the distance field
    shows can reach the band, so changing the seed never turns a scene that holds the band into an error.
    """
    lo, hi = BANDS[band]
    navigable = _navigable(grid)
    cells = np.argwhere(navigable)
    if len(cells) == 0:
        return None
    allow_straight = bool(rng.random() < straight_keep_fraction)
    need = 0.0 if allow_straight else min_ratio
    pair = _quick_draw(grid, distance_field, rng, cells, navigable, (lo, hi), need, max_goal_tries, starts_per_goal)
    if pair is None:
        pair = _thorough_draw(grid, distance_field, rng, navigable, (lo, hi), need)
    if pair is None:
        return None
    goal_xy, start_xy, geodesic, euclid = pair
    return Episode(
        episode_id=episode_id,
        scene_id=scene_id,
        start_position=[start_xy[0], start_xy[1], 0.0],
        start_rotation=yaw_to_quaternion(float(rng.uniform(-math.pi, math.pi))),
        goals=[{"position": [goal_xy[0], goal_xy[1], 0.0]}],
        info={"geodesic_distance": geodesic, "euclidean_distance": euclid, "difficulty": band},
        goal_image_pose={
            "position": [goal_xy[0], goal_xy[1], 0.0],
            "rotation": yaw_to_quaternion(float(rng.uniform(-math.pi, math.pi))),
        },
    )


_Pair = tuple[tuple[float, float], tuple[float, float], float, float]
"""goal xy, start xy, geodesic and Euclidean distance of one accepted start-goal pair."""


def _quick_draw(
    grid: OccupancyGrid, distance_field: Callable[[tuple[float, float]], np.ndarray], rng: np.random.Generator,
    cells: np.ndarray, navigable: np.ndarray, band: tuple[float, float], need: float, goals: int, starts: int,
) -> _Pair | None:
    """Random goals, a few random in-band starts each: cheap, and right at once in most scenes."""
    lo, hi = band
    for _ in range(goals):
        goal_xy = _cell_xy(grid, cells[rng.integers(len(cells))])
        dist = np.asarray(distance_field(goal_xy))
        in_band = np.argwhere(np.isfinite(dist) & (dist >= lo) & (dist < hi) & navigable)
        if len(in_band) == 0:
            continue
        for _ in range(starts):
            pair = _checked_pair(grid, dist, goal_xy, in_band[rng.integers(len(in_band))], band)
            if pair is not None and pair[2] / max(pair[3], 1e-6) >= need:
                return pair
    return None


def _thorough_draw(
    grid: OccupancyGrid, distance_field: Callable[[tuple[float, float]], np.ndarray], rng: np.random.Generator,
    navigable: np.ndarray, band: tuple[float, float], need: float, goals: int = 32, checks: int = 8,
) -> _Pair | None:
    """Goals that can reach the band, every in-band start of each at once; None if no goal can reach it.

    If no start of any of ``goals`` goals is bent enough (a scene that is one open room), the least
    straight in-band pair seen is taken: a scene that holds the band must not fail for its shape.
    """
    lo, hi = band
    reach_a, reach_b = _sweep(grid, distance_field, navigable)
    goal_cells = np.argwhere(navigable & ((reach_a >= lo) | (reach_b >= lo)))
    if len(goal_cells) == 0:
        return None
    best: tuple[float, _Pair] | None = None
    for _ in range(goals):
        goal_xy = _cell_xy(grid, goal_cells[rng.integers(len(goal_cells))])
        dist = np.asarray(distance_field(goal_xy))
        in_band = np.argwhere(np.isfinite(dist) & (dist >= lo) & (dist < hi) & navigable)
        if len(in_band) == 0:
            continue
        ratio = _ratios(grid, dist, goal_xy, in_band)
        for k in rng.permutation(np.flatnonzero(ratio >= need))[:checks]:
            pair = _checked_pair(grid, dist, goal_xy, in_band[k], band)
            if pair is not None and pair[2] / max(pair[3], 1e-6) >= need:
                return pair
        top = int(np.argmax(ratio))
        pair = _checked_pair(grid, dist, goal_xy, in_band[top], band)
        if pair is not None and (best is None or ratio[top] > best[0]):
            best = (float(ratio[top]), pair)
    return best[1] if best is not None else None


def _checked_pair(
    grid: OccupancyGrid, dist: np.ndarray, goal_xy: tuple[float, float], cell: np.ndarray, band: tuple[float, float]
) -> _Pair | None:
    """The pair with ``cell`` as start, unless the bilinear lookup (what the env reads) leaves the band."""
    from autonav.sim.geodesic import lookup

    start_xy = _cell_xy(grid, cell)
    geodesic = float(lookup(dist, grid, start_xy))
    if not band[0] <= geodesic < band[1]:  # bilinear lookup can differ from the cell value at the edges
        return None
    return goal_xy, start_xy, geodesic, math.hypot(goal_xy[0] - start_xy[0], goal_xy[1] - start_xy[1])


def _ratios(grid: OccupancyGrid, dist: np.ndarray, goal_xy: tuple[float, float], cells: np.ndarray) -> np.ndarray:
    """Geodesic / Euclidean distance from ``goal_xy`` to each of ``cells`` (cell centres)."""
    x = grid.origin[0] + (cells[:, 1] + 0.5) * grid.resolution
    y = grid.origin[1] + (cells[:, 0] + 0.5) * grid.resolution
    euclid = np.maximum(np.hypot(x - goal_xy[0], y - goal_xy[1]), 1e-6)
    return dist[cells[:, 0], cells[:, 1]] / euclid


def _sweep(
    grid: OccupancyGrid, distance_field: Callable[[tuple[float, float]], np.ndarray], navigable: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance fields (``-1`` where unreachable) of the two ends ``a``, ``b`` of the scene's longest path,
    found by a double sweep (a: farthest from any cell, b: farthest from a).

    A cell ``x`` at ``d(x, a) >= lo`` can be the goal of an episode starting ``lo`` m away or more: its own
    field rises from 0 to ``d(x, a)`` along the path to ``a`` in steps of one grid edge (< 0.2 m), so it
    passes through every band whose low end it reaches. That is the check "from the field".
    """
    def field_of(cell: np.ndarray) -> np.ndarray:
        dist = np.asarray(distance_field(_cell_xy(grid, cell)), dtype=np.float64)
        return np.where(np.isfinite(dist) & navigable, dist, -1.0)

    start = np.argwhere(navigable)[0]
    a = np.unravel_index(int(np.argmax(field_of(start))), navigable.shape)
    reach_a = field_of(np.asarray(a))
    b = np.unravel_index(int(np.argmax(reach_a)), navigable.shape)
    return reach_a, field_of(np.asarray(b))


def longest_geodesic(grid: OccupancyGrid, distance_field: Callable[[tuple[float, float]], np.ndarray]) -> float:
    """The scene's longest walkable distance in metres (double-sweep estimate, exact on tree-like layouts)."""
    navigable = _navigable(grid)
    if not navigable.any():
        return 0.0
    reach_a, reach_b = _sweep(grid, distance_field, navigable)
    return float(max(reach_a.max(), reach_b.max()))


def generate_episodes(
    split: str,
    num: int,
    seed: int = 0,
    bands: str | Sequence[str] = ("easy", "medium", "hard"),
    episodes_per_scene: int = 10,
    min_ratio: float = MIN_GEODESIC_RATIO,
    straight_keep_fraction: float = STRAIGHT_KEEP_FRACTION,
    sim_config: SimConfig | None = None,
    progress: Callable[[int], None] | None = None,
    scene_offset: int = 0,
) -> list[Episode]:
    """Generate ``num`` episodes over ``ceil(num / episodes_per_scene)`` scenes of ``split``, starting at its
    ``scene_offset``-th scene (so a fresh test set can skip the scenes of another one).

    Few episodes per scene is the default because scene-to-scene variance dominates a score: 100 episodes
    over 10 scenes say more than 200 over 4. Bands are balanced (round-robin over a shuffled order) and
    episodes are grouped by scene, so an environment walking the list rebuilds as few scenes as possible.
    Deterministic in ``seed``. ``progress(k)`` is called with the number of episodes added since the last call.
    """
    from autonav.sim.geodesic import distance_field
    from autonav.sim.splits import scene_id as make_scene_id

    if num < 1:
        raise EpisodeError(f"num: expected a positive number of episodes, got {num}")
    if episodes_per_scene < 1:
        raise EpisodeError(f"episodes_per_scene: expected >= 1, got {episodes_per_scene}")
    band_names = parse_bands(bands)
    seeds = scene_range(split, scene_offset, math.ceil(num / episodes_per_scene))
    rng = np.random.default_rng(seed)
    num_scenes = len(seeds)
    order = [band_names[i % len(band_names)] for i in range(num)]
    rng.shuffle(order)
    per_scene = [num // num_scenes + (1 if i < num % num_scenes else 0) for i in range(num_scenes)]

    episodes: list[Episode] = []
    cursor = 0
    for scene_seed, count in zip(seeds, per_scene):
        if count == 0:
            continue
        grid = scene_grid(scene_seed, sim_config)
        sid = make_scene_id(scene_seed)

        def field(goal: tuple[float, float], grid: OccupancyGrid = grid) -> np.ndarray:
            return distance_field(grid, goal)

        for band in order[cursor : cursor + count]:
            ep = sample_episode(grid, field, rng, band, str(len(episodes)), sid, min_ratio=min_ratio,
                                straight_keep_fraction=straight_keep_fraction)
            if ep is None:
                lo, hi = BANDS[band]
                raise EpisodeError(
                    f"scene {sid} of split {split} cannot hold a '{band}' episode ({lo}-{hi} m): its longest "
                    f"walkable distance is {longest_geodesic(grid, field):.1f} m; leave out --bands {band}"
                )
            episodes.append(ep)
            if progress is not None:
                progress(1)
        cursor += count
    return episodes


def scene_range(split: str, offset: int, wanted: int) -> list[int]:
    """Seeds of ``wanted`` consecutive scenes of ``split`` from its ``offset``-th (fewer if the split ends)."""
    from autonav.sim.splits import SPLITS

    if split not in SPLITS:
        raise EpisodeError(f"split: unknown split '{split}' (known: {', '.join(SPLITS)})")
    seeds = SPLITS[split]
    if not 0 <= offset < len(seeds):
        raise EpisodeError(f"scene offset {offset}: expected 0 <= offset < {len(seeds)} (the scenes of split {split})")
    return list(seeds[offset : offset + max(1, wanted)])
