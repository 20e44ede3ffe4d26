"""The SCNN's images and their pair labels, rendered and measured by the simulator.

* :func:`collect_image_set` draws camera poses in groups (:class:`~autonav.siamese.config.ImageSetConfig`),
  renders them and measures every same-scene pair: geodesic distance and view overlap
  (:mod:`autonav.siamese.geometry`). An :class:`ImageSet` holds the images and those two matrices, so the
  labels of any rule (:meth:`ImageSet.labels`) and any prefix of the set (:meth:`ImageSet.head`, the
  few-shot curve) come without rendering again.
* :class:`PairSampler` draws the balanced training pairs; pair ``k`` of iteration ``i`` depends only on
  ``(seed, i)``, so a resumed training draws what an uninterrupted one would have.
* :func:`probe_pairs` is the seed's Fig. 12 set-up: views at various distances from a goal pose, each looking
  at what the goal picture shows.

Label convention (the seed's): ``Y = 0`` for "the same place", ``Y = 1`` otherwise.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autonav.errors import CheckpointError, ConfigError
from autonav.siamese.config import ImageSetConfig, PairLabelConfig
from autonav.siamese.geometry import CameraView, seen_by, view_overlap
from autonav.sim.agent import AgentState, wrap_angle
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import scene_seeds
from autonav.utils.files import atomic_write_bytes

SIMILAR, DISSIMILAR = 0, 1
"""The seed's labels Y."""
_TRIES = 200
IMAGE_SET_VERSION = 1


@dataclass
class ImageSet:
    """Rendered views and the geometry of every pair (module docstring)."""

    rgb: np.ndarray
    """uint8 (N, H, W, 3)."""
    depth: np.ndarray
    """float32 (N, H, W): metric z-depth, metres (clipped at the far plane)."""
    poses: np.ndarray
    """float64 (N, 3): x, y, yaw."""
    scenes: np.ndarray
    """int64 (N,): scene seed of each view."""
    geodesic: np.ndarray
    """float64 (N, N): geodesic distance between the two positions; inf across scenes."""
    overlap: np.ndarray
    """float64 (N, N): :func:`~autonav.siamese.geometry.view_overlap`; 0 across scenes."""

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    def labels(self, rule: PairLabelConfig) -> np.ndarray:
        """int8 (N, N) of Y: 0 where the pair is the same place under ``rule``, else 1 (diagonal 0)."""
        same = np.isfinite(self.geodesic) & (self.geodesic <= rule.radius) & (self.overlap >= rule.min_overlap)
        np.fill_diagonal(same, True)
        return np.where(same, SIMILAR, DISSIMILAR).astype(np.int8)

    def head(self, n: int) -> ImageSet:
        """The first ``n`` views (whole groups first, scenes in turn): the few-shot curve's smaller sets."""
        if not 2 <= n <= len(self):
            raise ValueError(f"head: expected 2 <= n <= {len(self)}, got {n}")
        return ImageSet(self.rgb[:n], self.depth[:n], self.poses[:n], self.scenes[:n], self.geodesic[:n, :n],
                        self.overlap[:n, :n])

    def save(self, path: str | Path) -> None:
        """One compressed ``.npz``, written atomically."""
        buffer = io.BytesIO()
        np.savez_compressed(buffer, version=IMAGE_SET_VERSION, rgb=self.rgb, depth=self.depth, poses=self.poses,
                            scenes=self.scenes, geodesic=self.geodesic, overlap=self.overlap)
        atomic_write_bytes(Path(path), buffer.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> ImageSet:
        """Read :meth:`save`'s file (no pickles); anything else is one :class:`CheckpointError`."""
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                if int(data["version"]) != IMAGE_SET_VERSION:
                    raise CheckpointError(f"{path}: image set version {int(data['version'])}, expected "
                                          f"{IMAGE_SET_VERSION}")
                return cls(*(np.asarray(data[k]) for k in ("rgb", "depth", "poses", "scenes", "geodesic", "overlap")))
        except (OSError, KeyError, ValueError) as err:
            raise CheckpointError(f"{path}: not an image set ({type(err).__name__}); delete it and run again") from None


def _pose_near(sim: Simulator, rng: np.random.Generator, anchor: AgentState, radius: float,
               spread: float) -> AgentState | None:
    """A free pose within ``radius`` geodesic metres of ``anchor``, headed within ``spread`` radians of it."""
    for _ in range(_TRIES):
        r = radius * math.sqrt(float(rng.random()))
        theta = float(rng.uniform(-math.pi, math.pi))
        xy = (anchor.x + r * math.cos(theta), anchor.y + r * math.sin(theta))
        if not sim.grid.is_free(xy):
            continue
        if sim.geodesic_distance(xy, anchor.position) <= radius:
            return AgentState(float(xy[0]), float(xy[1]), wrap_angle(anchor.yaw + float(rng.uniform(-spread, spread))))
    return None


def sample_poses(sim: Simulator, rng: np.random.Generator, count: int, config: ImageSetConfig) -> list[AgentState]:
    """One group: an anchor pose and ``count - 1`` poses around it (:class:`ImageSetConfig`)."""
    spread = math.radians(config.yaw_spread)
    for _ in range(_TRIES):
        x, y = sim.sample_navigable_point(rng)
        anchor = AgentState(x, y, float(rng.uniform(-math.pi, math.pi)))
        group = [anchor]
        while len(group) < count:
            pose = _pose_near(sim, rng, anchor, config.group_radius, spread)
            if pose is None:
                break
            group.append(pose)
        if len(group) == count:
            return group
    raise ConfigError(f"scene {sim.scene.seed}: no group of {count} poses within {config.group_radius} m found; "
                      "raise group_radius")


def collect_image_set(config: ImageSetConfig, sim_config: SimConfig, seed: int, depth_tolerance: float = 0.1,
                      ) -> ImageSet:
    """Render ``config.images`` views in groups over ``config.scenes`` scenes and measure every pair.

    Deterministic in ``(config, sim_config, seed)``. Group ``g`` lies in scene ``g mod scenes``.
    """
    seeds = scene_seeds(config.split, config.scenes)
    sizes = [config.group_size] * (config.images // config.group_size)
    if config.images % config.group_size:
        sizes.append(config.images % config.group_size)
    if sizes[-1] == 1 and len(sizes) > 1:  # a lone view has no partner: it joins the group before
        sizes[-2:] = [sizes[-2] + 1]
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib_tag(config.split)]))
    poses: list[AgentState] = []
    scenes: list[int] = []
    for g, size in enumerate(sizes):
        scene = seeds[g % len(seeds)]
        sim = _simulator(scene, sim_config)
        group = sample_poses(sim, rng, size, config)
        poses += group
        scenes += [scene] * size
    return measure(poses, scenes, sim_config, depth_tolerance)


def zlib_tag(text: str) -> int:
    """A stable 32-bit number of ``text`` (seeds a draw by a name, e.g. the split)."""
    import zlib

    return zlib.crc32(text.encode())


_SIMS: dict[tuple[int, str], Simulator] = {}


def _simulator(scene: int, sim_config: SimConfig) -> Simulator:
    """One cached simulator per scene while a set is collected (:func:`close_simulators` frees them)."""
    key = (scene, repr(sim_config))
    if key not in _SIMS:
        if len(_SIMS) >= 4:
            close_simulators()
        _SIMS[key] = Simulator(scene, sim_config)
    return _SIMS[key]


def close_simulators() -> None:
    """Release the simulators :func:`collect_image_set` and :func:`probe_pairs` built."""
    for sim in _SIMS.values():
        sim.close()
    _SIMS.clear()


def measure(poses: list[AgentState], scenes: list[int], sim_config: SimConfig, depth_tolerance: float) -> ImageSet:
    """Render ``poses`` and measure every same-scene pair's geodesic distance and overlap."""
    n = len(poses)
    h, w = sim_config.height, sim_config.width
    rgb = np.zeros((n, h, w, 3), np.uint8)
    depth = np.zeros((n, h, w), np.float32)
    for i, (pose, scene) in enumerate(zip(poses, scenes)):
        frame = _simulator(scene, sim_config).render_at(pose)
        rgb[i], depth[i] = frame.rgb, frame.depth
    geodesic = np.full((n, n), np.inf)
    overlap = np.zeros((n, n))
    views = [CameraView(p, depth[i]) for i, p in enumerate(poses)]
    for j in range(n):
        sim = _simulator(scenes[j], sim_config)
        for i in range(n):
            if scenes[i] != scenes[j]:
                continue
            geodesic[i, j] = 0.0 if i == j else sim.geodesic_distance(poses[i].position, poses[j].position)
            if i < j:
                overlap[i, j] = overlap[j, i] = view_overlap(views[i], views[j], sim_config, depth_tolerance)
        overlap[j, j] = 1.0
    geodesic = np.minimum(geodesic, geodesic.T)  # the two lookups differ by interpolation only
    close_simulators()
    return ImageSet(rgb, depth, np.array([(p.x, p.y, p.yaw) for p in poses], dtype=np.float64),
                    np.asarray(scenes, dtype=np.int64), geodesic, overlap)


# -- training pairs ---------------------------------------------------------------------------------------
class PairSampler:
    """Balanced pairs of an :class:`ImageSet`: half the same place, half not (``hard`` of those from one scene)."""

    def __init__(self, images: ImageSet, rule: PairLabelConfig, seed: int, hard: float = 0.5) -> None:
        labels = images.labels(rule)
        i, j = np.triu_indices(len(images), k=1)
        same_scene = images.scenes[i] == images.scenes[j]
        similar = labels[i, j] == SIMILAR
        self.similar = np.stack([i[similar], j[similar]], axis=1)
        self.hard = np.stack([i[~similar & same_scene], j[~similar & same_scene]], axis=1)
        self.easy = np.stack([i[~same_scene], j[~same_scene]], axis=1)
        if len(self.similar) == 0:
            raise ConfigError(f"images: no two of the {len(images)} views show the same place under the label rule "
                              f"(radius {rule.radius} m, min_overlap {rule.min_overlap}); raise group_size or "
                              "lower labels.min_overlap")
        if len(self.hard) + len(self.easy) == 0:
            raise ConfigError(f"images: every pair of the {len(images)} views is the same place; spread them "
                              "over more scenes or raise group_radius")
        self.seed, self.hard_fraction = seed, hard

    def batch(self, iteration: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        """``(pairs (size, 2) int, Y (size,) int8)`` of ``iteration``: pair ``k`` is similar when ``k`` is even."""
        rng = np.random.default_rng([self.seed, iteration])
        pairs, labels = [], []
        for k in range(size):
            if k % 2 == 0:
                pool, y = self.similar, SIMILAR
            else:
                use_hard = len(self.easy) == 0 or (len(self.hard) > 0 and rng.random() < self.hard_fraction)
                pool, y = (self.hard if use_hard else self.easy), DISSIMILAR
            pair = pool[int(rng.integers(len(pool)))]
            pairs.append(pair if rng.random() < 0.5 else pair[::-1])
            labels.append(y)
        return np.asarray(pairs, dtype=np.int64), np.asarray(labels, dtype=np.int8)


def balanced_pairs(images: ImageSet, rule: PairLabelConfig, seed: int,
                   limit: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """A fixed test set: up to ``limit // 2`` similar pairs and as many dissimilar ones (half of them from one
    scene), so a chance classifier scores 50% (the seed's Table 4 baseline)."""
    sampler = PairSampler(images, rule, seed, hard=0.5)
    rng = np.random.default_rng([seed, 7])
    k = min(limit // 2, len(sampler.similar))
    similar = sampler.similar[rng.permutation(len(sampler.similar))[:k]]
    n_hard = min(len(sampler.hard), k // 2 if len(sampler.easy) else k)
    hard = sampler.hard[rng.permutation(len(sampler.hard))[:n_hard]]
    easy = sampler.easy[rng.permutation(len(sampler.easy))[:k - n_hard]] if len(sampler.easy) else sampler.easy
    pairs = np.concatenate([similar, hard, easy]).astype(np.int64)
    labels = np.concatenate([np.full(len(similar), SIMILAR), np.full(len(hard) + len(easy), DISSIMILAR)])
    return pairs, labels.astype(np.int8)


# -- the Fig. 12 set-up ------------------------------------------------------------------------------------
@dataclass
class ProbePairs:
    """Goal views and views at various distances from them that look at what the goal picture shows."""

    goal: ImageSet
    """The goal pictures, one per probe (only its images and poses are used)."""
    views: ImageSet
    """The probing views, ``per_goal`` per goal."""
    goal_index: np.ndarray
    """int64 (M,): the goal of each view."""
    geodesic: np.ndarray
    """float64 (M,): geodesic distance from the view's position to its goal's position, metres."""


def probe_pairs(split: str, scenes: int, goals_per_scene: int, per_goal: int, max_distance: float,
                sim_config: SimConfig, seed: int) -> ProbePairs:
    """The seed's Fig. 12 set-up on ``split``'s first ``scenes`` scenes.

    A goal is a random pose; its "target" is the surface point at the centre of its picture. A probing view
    stands at a uniform geodesic distance in ``[0, max_distance]`` metres from the goal and faces the target
    (within 10 degrees), and is kept only when the target is in its sight (not hidden): the agent of the seed
    approaching its goal.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib_tag("probe-" + split)]))
    goal_poses, goal_scenes, view_poses, view_scenes, owner, distances = [], [], [], [], [], []
    for scene in scene_seeds(split, scenes):
        sim = _simulator(scene, sim_config)
        for _ in range(goals_per_scene):
            goal, target = _goal_with_target(sim, rng, sim_config)
            field = sim.distance_field(goal.position)
            goal_poses.append(goal)
            goal_scenes.append(scene)
            for _ in range(per_goal):
                found = _probe_view(sim, rng, goal, target, field, max_distance, sim_config)
                if found is None:
                    continue
                view_poses.append(found[0])
                view_scenes.append(scene)
                owner.append(len(goal_poses) - 1)
                distances.append(found[1])
    goals = _render_only(goal_poses, goal_scenes, sim_config)
    views = _render_only(view_poses, view_scenes, sim_config)
    close_simulators()
    return ProbePairs(goals, views, np.asarray(owner, np.int64), np.asarray(distances, np.float64))


def _goal_with_target(sim: Simulator, rng: np.random.Generator, sim_config: SimConfig) -> tuple[AgentState, np.ndarray]:
    for _ in range(_TRIES):
        x, y = sim.sample_navigable_point(rng)
        goal = AgentState(x, y, float(rng.uniform(-math.pi, math.pi)))
        depth = sim.render_at(goal).depth
        h, w = depth.shape
        z = float(depth[h // 2, w // 2])
        if z < sim_config.far * 0.99:
            forward = np.array([math.cos(goal.yaw), math.sin(goal.yaw), 0.0])
            target = np.array([x, y, sim_config.camera_height]) + z * forward
            return goal, target
    raise ConfigError(f"scene {sim.scene.seed}: no goal view with a surface in its centre")


def _probe_view(sim: Simulator, rng: np.random.Generator, goal: AgentState, target: np.ndarray, field: np.ndarray,
                max_distance: float, sim_config: SimConfig) -> tuple[AgentState, float] | None:
    from autonav.sim.geodesic import lookup

    wanted = float(rng.uniform(0.0, max_distance))
    free = np.argwhere(np.isfinite(field) & sim.grid.free & (np.abs(field - wanted) < 0.1))
    for _ in range(16 if len(free) else 0):
        i, j = free[int(rng.integers(len(free)))]
        xy = sim.grid.cell_to_world((int(i), int(j)))
        if not sim.grid.is_free(xy):
            continue
        yaw = math.atan2(target[1] - xy[1], target[0] - xy[0]) + math.radians(float(rng.uniform(-10.0, 10.0)))
        pose = AgentState(float(xy[0]), float(xy[1]), wrap_angle(yaw))
        if _sees_point(sim, pose, target, sim_config):
            return pose, float(lookup(field, sim.grid, xy))
    return None


def _sees_point(sim: Simulator, pose: AgentState, point: np.ndarray, sim_config: SimConfig) -> bool:
    """Whether ``point`` is in ``pose``'s picture and not hidden by a nearer surface."""
    view = CameraView(pose, sim.render_at(pose).depth)
    return bool(seen_by(point[None, :], view, sim_config, 0.1)[0])


def _render_only(poses: list[AgentState], scenes: list[int], sim_config: SimConfig) -> ImageSet:
    n = len(poses)
    h, w = sim_config.height, sim_config.width
    rgb = np.zeros((n, h, w, 3), np.uint8)
    depth = np.zeros((n, h, w), np.float32)
    for i, (pose, scene) in enumerate(zip(poses, scenes)):
        frame = _simulator(scene, sim_config).render_at(pose)
        rgb[i], depth[i] = frame.rgb, frame.depth
    empty = np.zeros((n, n))
    return ImageSet(rgb, depth, np.array([(p.x, p.y, p.yaw) for p in poses], dtype=np.float64).reshape(n, 3),
                    np.asarray(scenes, np.int64), empty + np.inf, empty)


def iterate_pairs(pairs: np.ndarray, batch: int) -> Iterator[np.ndarray]:
    """``pairs`` in chunks of ``batch`` rows (for batched scoring)."""
    for start in range(0, len(pairs), batch):
        yield pairs[start:start + batch]


__all__ = ["DISSIMILAR", "ImageSet", "PairSampler", "ProbePairs", "SIMILAR", "balanced_pairs", "close_simulators",
           "collect_image_set", "iterate_pairs", "measure", "probe_pairs", "sample_poses"]
