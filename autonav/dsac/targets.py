"""The fixed targets of the seed's setting, their goal pictures, and the episodes that lead to them.

Zhu et al. (and the seed, §5.1.1) train on a few scenes with a few fixed targets each: an episode starts at
a random pose and ends when the agent reaches its target, whose picture it was given. Here a target is a
pose in a ``train``-split scene (:class:`Target`); :func:`resolve_targets` draws them or checks given ones
(a pose inside an obstacle, or cut off from the scene's connected free space, is one ``ConfigError``), and
:func:`target_episodes` makes episodes in the project's :class:`~autonav.episodes.Episode` format, so the
ImageNav env renders the goal picture at ``goal_image_pose`` and `autonav eval` reads them from a file.

Start headings are a whole number of turns from the target's, as in THOR's grid world, so the target's own
view is reachable by turning. :func:`new_targets` finds poses a given number of actions from a trained
target (the seed's new-target study, §5.2.2), by breadth-first search over the real kinematics.
:func:`expert_steps` is the reference path length: the shortest-path expert's own step count. Geometry only:
no torch.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from autonav.episodes import Episode, yaw_to_quaternion
from autonav.errors import ConfigError, EpisodeError
from autonav.sim.agent import NUM_MOTION_ACTIONS, AgentState, wrap_angle
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import parse_scene_id, scene_id


@dataclass(frozen=True)
class Target:
    """A fixed target: a pose in a training scene (yaw in radians) whose view is the goal picture."""

    scene_id: str
    x: float
    y: float
    yaw: float

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)

    @property
    def state(self) -> AgentState:
        return AgentState(self.x, self.y, self.yaw)

    @property
    def name(self) -> str:
        return f"{self.scene_id}@({self.x:.2f},{self.y:.2f},{math.degrees(self.yaw):.0f})"

    def to_dict(self) -> dict[str, Any]:
        return {"scene_id": self.scene_id, "x": self.x, "y": self.y, "yaw": self.yaw}

    @classmethod
    def from_dict(cls, data: Any, where: str) -> Target:
        try:
            return cls(str(data["scene_id"]), float(data["x"]), float(data["y"]), float(data["yaw"]))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{where}: a target needs scene_id, x, y and yaw, got {data!r:.80}") from None


class SceneSims:
    """One geometry-only :class:`Simulator` per scene, built on first use (the renderer starts only if asked)."""

    def __init__(self, sim_config: SimConfig) -> None:
        self.sim_config = sim_config
        self._sims: dict[str, Simulator] = {}

    def __call__(self, scene: str) -> Simulator:
        if scene not in self._sims:
            self._sims[scene] = Simulator(parse_scene_id(scene), self.sim_config)
        return self._sims[scene]

    def close(self) -> None:
        for sim in self._sims.values():
            sim.close()
        self._sims.clear()


def check_target(sim: Simulator, target: Target, where: str) -> None:
    """Refuse a target the agent cannot stand on or reach: one ConfigError naming ``where``."""
    if not sim.grid.is_free(target.xy):
        raise ConfigError(f"{where}: target pose ({target.x:.2f}, {target.y:.2f}) is inside an obstacle (or outside) "
                          f"of {target.scene_id}; move it onto free floor")
    i, j = sim.grid.world_to_cell(target.xy)
    if not sim.grid.largest_component[i, j]:
        raise ConfigError(f"{where}: target pose ({target.x:.2f}, {target.y:.2f}) is cut off from the connected free "
                          f"space of {target.scene_id}; no start could reach it")


def resolve_targets(scenes: Sequence[int], per_scene: int, given: Sequence[Any], min_depth: float, seed: int,
                    sims: SceneSims) -> list[Target]:
    """The run's targets, grouped by scene in ``scenes`` order: the ``given`` ones (``TargetConfig``s, each
    checked) or ``per_scene`` drawn in each scene from ``seed``."""
    if given:
        out = []
        for i, t in enumerate(given):
            target = Target(scene_id(t.scene), float(t.x), float(t.y), wrap_angle(math.radians(t.yaw)))
            check_target(sims(target.scene_id), target, f"dsac.targets[{i}]")
            out.append(target)
        order = [scene_id(s) for s in scenes]
        return sorted(out, key=lambda t: order.index(t.scene_id))
    out = []
    for k, seed_k in enumerate(scenes):
        rng = np.random.default_rng([seed, 7919, k])
        out += draw_targets(sims(scene_id(seed_k)), per_scene, rng, min_depth)
    return out


def draw_targets(sim: Simulator, count: int, rng: np.random.Generator, min_depth: float,
                 tries: int = 200) -> list[Target]:
    """``count`` targets in ``sim``'s connected free space, at least 1 m apart, each with a view whose median
    depth is at least ``min_depth`` (a goal picture of a wall at arm's length tells the agent nothing)."""
    turn = math.radians(sim.config.turn_degrees)
    chosen: list[Target] = []
    for _ in range(tries * count):
        if len(chosen) == count:
            break
        x, y = sim.sample_navigable_point(rng)
        yaw = wrap_angle(turn * int(rng.integers(max(1, round(2 * math.pi / turn)))))
        if any(math.hypot(x - t.x, y - t.y) < 1.0 for t in chosen):
            continue
        target = Target(scene_id(sim.scene.seed), float(x), float(y), float(yaw))
        if min_depth > 0 and float(np.median(sim.render_at(target.state).depth)) < min_depth:
            continue
        chosen.append(target)
    if len(chosen) < count:
        raise ConfigError(f"dsac.targets_per_scene: found only {len(chosen)} of {count} targets in "
                          f"{scene_id(sim.scene.seed)} with a view of at least {min_depth} m (dsac.min_target_depth)")
    return chosen


def goal_picture(sim: Simulator, target: Target) -> tuple[np.ndarray, np.ndarray]:
    """The target's goal picture as the ImageNav env gives it: ``(rgb uint8 HxWx3, depth float32 HxWx1)``."""
    from autonav.envs.imagenav import normalise_depth

    frame = sim.render_at(target.state)
    return np.ascontiguousarray(frame.rgb, dtype=np.uint8), normalise_depth(frame.depth, sim.config.far)


# -- episodes ---------------------------------------------------------------------------------------------
def draw_start(sim: Simulator, target: Target, min_distance: float, max_distance: float,
               rng: np.random.Generator) -> AgentState:
    """A random start for ``target``: a free point whose geodesic distance is in ``[min, max]`` (``max`` 0:
    any), heading a whole number of turns from the target's."""
    field = sim.distance_field(target.xy)
    ok = np.isfinite(field) & (field >= min_distance) & sim.grid.largest_component
    if max_distance > 0:
        ok &= field <= max_distance
    cells = np.argwhere(ok)
    if len(cells) == 0:
        raise ConfigError(f"dsac.task: no start {min_distance}-{max_distance or 'any'} m from target {target.name}")
    for _ in range(64):
        i, j = cells[int(rng.integers(len(cells)))]
        u, v = rng.random(2) * 0.98 + 0.01
        res = sim.grid.resolution
        xy = (float(sim.grid.origin[0] + (j + u) * res), float(sim.grid.origin[1] + (i + v) * res))
        d = sim.geodesic_distance(xy, target.xy)
        if sim.grid.is_free(xy) and math.isfinite(d) and d >= min_distance and (not max_distance or d <= max_distance):
            turn = math.radians(sim.config.turn_degrees)
            k = int(rng.integers(max(1, round(2 * math.pi / turn))))
            return AgentState(xy[0], xy[1], wrap_angle(target.yaw + k * turn))
    raise ConfigError(f"dsac.task: could not place a start for target {target.name}")


def episode_to(target: Target, start: AgentState, episode_id: str, sim: Simulator, target_index: int) -> Episode:
    """The project's episode record for ``start`` -> ``target`` (goal picture at the target's pose)."""
    geodesic = sim.geodesic_distance(start.position, target.xy)
    return Episode(
        episode_id=episode_id, scene_id=target.scene_id, start_position=[start.x, start.y, 0.0],
        start_rotation=yaw_to_quaternion(start.yaw), goals=[{"position": [target.x, target.y, 0.0]}],
        info={"geodesic_distance": float(geodesic),
              "euclidean_distance": float(math.hypot(start.x - target.x, start.y - target.y)),
              "dsac_target": int(target_index)},
        goal_image_pose={"position": [target.x, target.y, 0.0], "rotation": yaw_to_quaternion(target.yaw)})


def target_episodes(targets: Sequence[Target], per_target: int, min_distance: float, max_distance: float,
                    rng: np.random.Generator, sims: SceneSims, prefix: str) -> list[Episode]:
    """``per_target`` episodes to each target (random starts), grouped by target in order."""
    out = []
    for k, target in enumerate(targets):
        sim = sims(target.scene_id)
        for e in range(per_target):
            start = draw_start(sim, target, min_distance, max_distance, rng)
            out.append(episode_to(target, start, f"{prefix}-t{k}-{e}", sim, k))
    return out


def target_of(episode: Episode) -> Target:
    """The target an episode leads to (its goal position and goal-picture heading)."""
    gx, gy = episode.goal_xy
    return Target(episode.scene_id, gx, gy, float(episode.goal_image_yaw))


def target_index(episode: Episode, targets: Sequence[Target], tolerance: float = 1e-3) -> int | None:
    """Index of the trained target ``episode`` leads to, or None for a new target."""
    stored = episode.info.get("dsac_target")
    if isinstance(stored, int) and 0 <= stored < len(targets) and _same(targets[stored], target_of(episode), tolerance):
        return stored
    goal = target_of(episode)
    return next((k for k, t in enumerate(targets) if _same(t, goal, tolerance)), None)


def _same(a: Target, b: Target, tolerance: float) -> bool:
    return (a.scene_id == b.scene_id and abs(a.x - b.x) < tolerance and abs(a.y - b.y) < tolerance
            and abs(wrap_angle(a.yaw - b.yaw)) < tolerance)


# -- new targets and the reference path length -----------------------------------------------------------
def _pose_key(state: AgentState) -> tuple[float, float, float]:
    return (round(state.x, 4), round(state.y, 4), round(wrap_angle(state.yaw), 4))


def poses_at_steps(sim: Simulator, start: AgentState, steps: int) -> list[AgentState]:
    """Poses whose fewest actions from ``start`` is exactly ``steps`` (breadth-first over the 3 motion
    actions with the simulator's kinematics, wall sliding included)."""
    frontier, seen = [start], {_pose_key(start)}
    for _ in range(steps):
        nxt = []
        for state in frontier:
            for action in range(NUM_MOTION_ACTIONS):
                moved, _ = sim.peek(state, action)
                key = _pose_key(moved)
                if key not in seen:
                    seen.add(key)
                    nxt.append(moved)
        frontier = nxt
    return frontier


def new_targets(sim: Simulator, target: Target, steps: int, count: int, rng: np.random.Generator,
                min_separation: float) -> list[Target]:
    """Up to ``count`` new targets ``steps`` actions from ``target`` (the seed's "k steps away"), each at a
    different place: at least ``min_separation`` metres from it (a pure turn is the same location)."""
    poses = [p for p in poses_at_steps(sim, target.state, steps)
             if math.hypot(p.x - target.x, p.y - target.y) >= min_separation and sim.grid.is_free(p.position)]
    if not poses:
        return []
    picks = rng.choice(len(poses), size=min(count, len(poses)), replace=False)
    return [Target(target.scene_id, float(poses[i].x), float(poses[i].y), float(poses[i].yaw)) for i in picks]


def expert_steps(sim: Simulator, episode: Episode, success_distance: float, max_steps: int) -> int:
    """Steps the shortest-path expert takes from the episode's start to within ``success_distance`` of its goal
    (capped at ``max_steps``): the "shortest path" path lengths are compared with (seed Table 3)."""
    expert = ShortestPathExpert(sim, episode.goal_xy, goal_radius=success_distance, with_stop=False)
    state = AgentState(*episode.start_xy, episode.start_yaw)
    for step in range(max_steps):
        if expert.distance(state.position) < success_distance:
            return step
        state, _ = sim.peek(state, expert.action(state))
    return max_steps


def scene_order(targets: Iterable[Target]) -> list[str]:
    """The scenes of ``targets`` in first-seen order (one head each)."""
    return list(dict.fromkeys(t.scene_id for t in targets))


def check_episode_scenes(episodes: Iterable[Episode], scenes: Sequence[str], where: str) -> None:
    """Refuse an episode in a scene the agent has no head for (one line naming the scene and the heads)."""
    for ep in episodes:
        if ep.scene_id not in scenes:
            raise EpisodeError(f"{where}: episode {ep.episode_id} is in scene {ep.scene_id}, which has no head in this "
                               f"agent (heads: {', '.join(scenes)}); evaluate on its training scenes, e.g. "
                               "--episodes-file RUN/episodes/eval.json.gz --split train")


__all__ = ["SceneSims", "Target", "check_episode_scenes", "check_target", "draw_start", "draw_targets",
           "episode_to", "expert_steps", "goal_picture", "new_targets", "poses_at_steps", "resolve_targets",
           "scene_order", "target_episodes", "target_index", "target_of"]
