"""Multi-goal expert demonstrations for imitation learning of the topological-memory agent (supplement §5.2).

The supplement's oracle "sequentially searches for multiple targets in order" so that a demonstration holds
enough to build a non-trivial memory, and the memory is kept across target changes. Here the oracle is the
shortest-path expert: it walks to a goal, calls STOP once within ``stop_distance`` (well inside the
ImageNav success radius), and the next goal starts from where it stopped -- no reset. Each next goal is
drawn at a geodesic distance, from the current pose, inside one of ``bands`` (the supplement draws targets
3-10 m apart; :data:`autonav.episodes.BANDS` has the ranges).

DART-style noise: with probability ``action_noise`` a motion step executes a random motion action while
the label stays the expert's action for the state actually reached, so the data also shows recoveries.
STOP is never perturbed, so STOP labels sit exactly at goal switches (and at the end of the demonstration).

Storage: one shard store (:mod:`autonav.data.shards`); shard ``j`` holds whole demonstrations in two files,
so the goal pictures are stored once per goal instead of being copied onto every step.

``shard_<j>.npz`` -- per step (the store's frames, streamable with :class:`~autonav.data.shards.FrameShards`):

============ ====================== =================================================================
field        per-step dtype / shape meaning
============ ====================== =================================================================
rgb          uint8 (H, W, 3)        camera image
depth        float16 (H, W, 1)      metres / far in [0, 1], exactly the env's ``depth`` sensor
action       int64                  the label: the expert's action (``Action``, STOP = 3)
label        float32 (4,)           the expert's soft label (``ShortestPathExpert.action_probs``)
executed     int64                  the action actually taken (differs from ``action`` under noise)
goal_index   int64                  which goal of the demonstration is being searched
demo         int64                  demonstration id, unique in the store
step         int64                  step within the demonstration (0 at its start)
scene        int64                  scene seed
pose         float64 (3,)           agent ``(x, y, yaw)`` when the step's observation was taken
geodesic     float32                geodesic distance to the current goal, metres
============ ====================== =================================================================

``goals_<j>.npz`` -- per goal, ordered by ``(demo, goal_index)``: ``goal_rgb`` uint8 (H, W, 3),
``goal_depth`` float16 (H, W, 1) (the ImageNav goal picture and its depth, rendered at the goal pose),
``demo``, ``goal_index``, ``scene`` int64, ``goal_pose`` float64 (3,) (goal position and the picture's
yaw), ``start_pose`` float64 (3,) (where the search for this goal began), ``start_geodesic`` float32,
``band`` int64 (index in :data:`BAND_NAMES`), ``reached`` bool, ``steps`` int64 (steps spent on the goal).
The index entry of a shard names its goals file (``goals_file``) and counts its goals and demonstrations.

Demonstration ``i`` depends only on ``(seed, i)`` and its scene, never on the shard layout or the worker
that made it; shards are written atomically and a resumed collection keeps the shards already written.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from autonav.config import ConfigValueError, bounded, check_bounds, seed_field, to_dict
from autonav.data.collect import ShardJob, collect_shards, shard_file
from autonav.data.shards import INDEX_NAME, FrameShards
from autonav.envs.imagenav import normalise_depth, stitch_panorama
from autonav.episodes import BANDS, MIN_GEODESIC_RATIO, STRAIGHT_KEEP_FRACTION
from autonav.errors import ConfigError, EpisodeError
from autonav.sim.agent import NUM_MOTION_ACTIONS, Action, AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.geodesic import lookup
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.worker_cache import close_worker_simulator, worker_simulator
from autonav.sim.splits import SPLITS, scene_seeds
from autonav.utils.json_data import json_plain

KIND = "multigoal-demonstrations"
VERSION = 1
BAND_NAMES: tuple[str, ...] = tuple(BANDS)
"""Band names in the order ``goals_<j>.npz`` numbers them."""
GOAL_CANDIDATES = 16
"""Goal cells tried per band before the near-straight rule is relaxed."""


@dataclass
class MultiGoalDemoConfig:
    """What to demonstrate; every field except ``workers`` is recorded in the store's provenance."""

    demos: int = bounded(96, ge=1)
    """Number of demonstrations."""
    scenes: int = bounded(16, ge=1)
    """They come from the first ``scenes`` scenes of ``split``, in scene-major blocks."""
    split: str = "train"
    goals_per_demo: int = bounded(3, ge=1)
    """Goals searched in a row, without reset, in one demonstration."""
    bands: list[str] = field(default_factory=lambda: ["medium"])
    """Each next goal lies at a geodesic distance from the current pose in one of these bands."""
    success_distance: float = bounded(1.0, gt=0.0)
    """ImageNav success radius (metres); the expert stops well inside it."""
    stop_distance: float = bounded(0.5, gt=0.0)
    """The expert calls STOP once its geodesic distance to the goal is below this."""
    action_noise: float = bounded(0.1, ge=0.0, lt=1.0)
    """DART-style: probability of executing a random motion action instead of the expert's (label unchanged)."""
    max_steps_per_goal: int = bounded(200, ge=1)
    """A goal not reached within this many steps ends the demonstration (recorded as not reached)."""
    panorama: bool = False
    """Observe and picture the goals as 4-camera panoramas stitched like ImageNav's (needs ``sim.hfov = 90``)."""
    demos_per_shard: int = bounded(16, ge=1)
    workers: int = bounded(2, ge=0)
    """Processes (spawned); 0 or 1 collects in this process. Does not change the data."""
    seed: int = seed_field()

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.split not in SPLITS:
            raise ConfigValueError("split", f"expected one of {list(SPLITS)}, got {self.split!r}")
        if self.scenes > len(SPLITS[self.split]):
            raise ConfigValueError("scenes", f"expected 1..{len(SPLITS[self.split])} for split {self.split}, "
                                   f"got {self.scenes}")
        if not self.bands or any(b not in BANDS for b in self.bands):
            raise ConfigValueError("bands", f"expected a non-empty subset of {list(BANDS)}, got {self.bands}")
        if not self.stop_distance <= self.success_distance:
            raise ConfigValueError("stop_distance", f"expected in (0, success_distance={self.success_distance}], "
                                   f"got {self.stop_distance}")


# --------------------------------------------------------------------------------------------------------
# One demonstration


def sample_next_goal(
    sim: Simulator, xy: tuple[float, float], rng: np.random.Generator, bands: Sequence[str]
) -> tuple[tuple[float, float], str]:
    """A goal on the largest free region whose geodesic distance from ``xy`` lies in a band of ``bands``.

    Like :func:`autonav.episodes.sample_episode`, but the start is fixed (the current pose) and the goal is
    drawn on the start's distance field. The near-straight rule is applied the same way (one coin per goal)
    and relaxed when no candidate satisfies it; a band with no cell at that distance falls back to the
    other listed bands. Raises :class:`EpisodeError` if none of them fits the scene.
    """
    drawn = bands[int(rng.integers(len(bands)))]
    grid = sim.grid
    dist = sim.distance_field(xy)
    navigable = grid.largest_component
    allow_straight = bool(rng.random() < STRAIGHT_KEEP_FRACTION)
    for band in dict.fromkeys([drawn, *bands]):
        lo, hi = BANDS[band]
        cells = np.argwhere(np.isfinite(dist) & (dist >= lo) & (dist < hi) & navigable)
        if len(cells) == 0:
            continue
        fallback: tuple[float, float] | None = None
        for _ in range(GOAL_CANDIDATES):
            i, j = cells[int(rng.integers(len(cells)))]
            goal = grid.cell_to_world((int(i), int(j)))
            goal = (float(goal[0]), float(goal[1]))
            geodesic = float(lookup(dist, grid, goal))
            if not lo <= geodesic < hi:  # bilinear lookup can differ from the cell value at the band's edges
                continue
            fallback = fallback or goal
            euclid = math.hypot(goal[0] - xy[0], goal[1] - xy[1])
            if allow_straight or geodesic / max(euclid, 1e-6) >= MIN_GEODESIC_RATIO:
                return goal, band
        if fallback is not None:
            return fallback, band
    raise EpisodeError(f"bands {list(bands)}: no goal at such a distance from ({xy[0]:.2f}, {xy[1]:.2f}) "
                       f"in scene seed {sim.scene.seed}")


def _view(sim: Simulator, state: AgentState | None, panorama: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(rgb uint8, depth float16 HxWx1)`` from ``state`` (None: the agent's pose), as ImageNav observes it."""
    if panorama:
        rgb, depth = stitch_panorama(sim.render_panorama(state))
    else:
        frame = sim.render() if state is None else sim.render_at(state)
        rgb, depth = frame.rgb, frame.depth
    return np.ascontiguousarray(rgb, dtype=np.uint8), normalise_depth(depth, sim.config.far).astype(np.float16)


def demonstrate(
    sim: Simulator, config: MultiGoalDemoConfig, demo_id: int, seed: int
) -> tuple[dict[str, list[Any]], dict[str, list[Any]]]:
    """Run demonstration ``demo_id`` in ``sim``'s scene: per-step rows and per-goal rows (module doc).

    The random start, the goals, the goal pictures' yaws and the noise come from one generator seeded by
    ``(seed, demo_id)``, so the demonstration does not depend on what the simulator did before.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, demo_id]))
    scene = int(sim.scene.seed if sim.scene.seed is not None else -1)
    x, y = sim.sample_navigable_point(rng)
    sim.set_state(AgentState(x, y, float(rng.uniform(-math.pi, math.pi))))
    steps: dict[str, list[Any]] = {k: [] for k in ("rgb", "depth", "action", "label", "executed", "goal_index",
                                                   "pose", "geodesic")}
    goals: dict[str, list[Any]] = {k: [] for k in ("goal_rgb", "goal_depth", "goal_index", "goal_pose",
                                                   "start_pose", "start_geodesic", "band", "reached", "steps")}
    rgb, depth = _view(sim, None, config.panorama)
    for g in range(config.goals_per_demo):
        start = sim.state  # the previous goal's STOP pose: no reset between goals
        goal_xy, band = sample_next_goal(sim, start.position, rng, config.bands)
        # The goal picture looks along a random heading, as sample_episode draws goal_image_pose.
        goal_pose = AgentState(goal_xy[0], goal_xy[1], float(rng.uniform(-math.pi, math.pi)))
        goal_rgb, goal_depth = _view(sim, goal_pose, config.panorama)
        expert = ShortestPathExpert(sim, goal_xy, config.stop_distance, with_stop=True)
        reached, taken = False, 0
        while taken < config.max_steps_per_goal:
            state = sim.state
            d = expert.distance(state.position)
            label = expert.action_probs(state)
            action = expert.action(state)
            executed = action
            if action != Action.STOP and config.action_noise > 0 and rng.random() < config.action_noise:
                executed = int(rng.integers(NUM_MOTION_ACTIONS))
            steps["rgb"].append(rgb)
            steps["depth"].append(depth)
            steps["action"].append(action)
            steps["label"].append(label)
            steps["executed"].append(executed)
            steps["goal_index"].append(g)
            steps["pose"].append((state.x, state.y, state.yaw))
            steps["geodesic"].append(d)
            taken += 1
            if action == Action.STOP:
                # All motions blocked also yields STOP; only a STOP inside the radius counts as reaching it.
                reached = d < config.stop_distance
                break  # the view stays valid: the next goal starts from this very pose
            sim.step(executed)
            rgb, depth = _view(sim, None, config.panorama)
        goals["goal_rgb"].append(goal_rgb)
        goals["goal_depth"].append(goal_depth)
        goals["goal_index"].append(g)
        goals["goal_pose"].append((goal_pose.x, goal_pose.y, goal_pose.yaw))
        goals["start_pose"].append((start.x, start.y, start.yaw))
        goals["start_geodesic"].append(expert.distance(start.position))
        goals["band"].append(BAND_NAMES.index(band))
        goals["reached"].append(reached)
        goals["steps"].append(taken)
        if not reached:
            break  # a goal the expert cannot reach would make the following STOP labels meaningless
    steps["demo"] = [demo_id] * len(steps["action"])
    steps["step"] = list(range(len(steps["action"])))
    steps["scene"] = [scene] * len(steps["action"])
    goals["demo"] = [demo_id] * len(goals["goal_index"])
    goals["scene"] = [scene] * len(goals["goal_index"])
    return steps, goals


# --------------------------------------------------------------------------------------------------------
# Collection (one shard per job)

_STEP_DTYPES = {"rgb": np.uint8, "depth": np.float16, "action": np.int64, "label": np.float32,
                "executed": np.int64, "goal_index": np.int64, "demo": np.int64, "step": np.int64,
                "scene": np.int64, "pose": np.float64, "geodesic": np.float32}
_GOAL_DTYPES = {"goal_rgb": np.uint8, "goal_depth": np.float16, "demo": np.int64, "goal_index": np.int64,
                "scene": np.int64, "goal_pose": np.float64, "start_pose": np.float64,
                "start_geodesic": np.float32, "band": np.int64, "reached": np.bool_, "steps": np.int64}


@dataclass(frozen=True)
class _Work:
    """A shard's demonstrations (ids and scenes) and the settings to replay them (``ShardJob.work``)."""

    demos: list[int]
    scenes: list[int]
    config: dict[str, Any]
    sim: dict[str, Any]


def _demonstrate_shard(job: ShardJob) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Worker: demonstrate one shard's demos; returns its goals arrays and its frames arrays, in the order
    of ``job.files`` (:func:`collect_shards` writes the goals file first, the frames file last: the frames
    file's existence marks the shard as whole on resume)."""
    work: _Work = job.work
    config = MultiGoalDemoConfig(**work.config)
    step_rows: dict[str, list[Any]] = {k: [] for k in _STEP_DTYPES}
    goal_rows: dict[str, list[Any]] = {k: [] for k in _GOAL_DTYPES}
    for demo_id, scene in zip(work.demos, work.scenes):
        steps, goals = demonstrate(worker_simulator(scene, work.sim), config, demo_id, config.seed)
        for k in _STEP_DTYPES:
            step_rows[k].extend(steps[k])
        for k in _GOAL_DTYPES:
            goal_rows[k].extend(goals[k])
    frames = {k: np.asarray(np.stack(v) if k in ("rgb", "depth") else v, dtype=_STEP_DTYPES[k])
              for k, v in step_rows.items()}
    goal_arrays = {k: np.asarray(np.stack(v) if k in ("goal_rgb", "goal_depth") else v, dtype=_GOAL_DTYPES[k])
                   for k, v in goal_rows.items()}
    return goal_arrays, frames


def _summarise(job: ShardJob, files: Sequence[dict[str, np.ndarray]]) -> dict[str, Any]:
    """The shard's index entry beyond ``file`` and ``frames``: its goals file, goal and demo counts, stats."""
    goals, _ = files
    return {"goals_file": job.files[0], "goals": int(goals["demo"].shape[0]), "demos": len(job.work.demos),
            "stats": {"goals_reached": float(goals["reached"].sum()), "goal_steps": float(goals["steps"].sum())}}


def _provenance(config: MultiGoalDemoConfig, sim: SimConfig) -> dict[str, Any]:
    settings = {k: v for k, v in to_dict(config).items() if k != "workers"}
    record = {"kind": KIND, "version": VERSION, **settings, "scene_seeds": scene_seeds(config.split, config.scenes),
              "sim": to_dict(sim)}
    return json_plain(record)  # tuples -> lists, as the index reads back


def collect_multigoal_demos(
    config: MultiGoalDemoConfig,
    sim_config: SimConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
) -> FrameShards:
    """Demonstrate ``config.demos`` multi-goal searches into the shard store ``out_dir`` and return it.

    The rule of :mod:`autonav.data.collect`: a complete store made with the same settings is returned as
    it is; ``resume=True`` continues an interrupted one (shards already written are kept, so nothing is
    duplicated; without it an interrupted store is refused); a store made with other settings is a
    :class:`ConfigError` naming the field, and so is a non-empty folder without a store.
    With ``workers > 1`` the workers are spawned, so a script calling this needs the
    ``if __name__ == "__main__":`` guard (without it every worker re-runs the script and the pool hangs).
    """
    if config.panorama and abs(sim_config.hfov - 90.0) > 1e-6:
        raise ConfigError(f"panorama: needs sim.hfov = 90 so 4 cameras cover 360 degrees, got {sim_config.hfov}")
    provenance = _provenance(config, sim_config)
    seeds = provenance["scene_seeds"]
    demo_scene = [int(seeds[i * len(seeds) // config.demos]) for i in range(config.demos)]  # scene-major blocks
    config_fields, sim_fields = to_dict(config), to_dict(sim_config)
    jobs = []
    for shard, first in enumerate(range(0, config.demos, config.demos_per_shard)):
        ids = list(range(first, min(first + config.demos_per_shard, config.demos)))
        jobs.append(ShardJob(shard, (shard_file(shard, "goals"), shard_file(shard)),
                             _Work(ids, [demo_scene[i] for i in ids], config_fields, sim_fields)))
    h, w = (sim_config.height, 4 * sim_config.width) if config.panorama else (sim_config.height, sim_config.width)
    return collect_shards(out_dir, jobs, provenance, _demonstrate_shard, summarise=_summarise,
                          cleanup=close_worker_simulator, image_size=[h, w], workers=config.workers, resume=resume,
                          progress=progress, desc="multi-goal demos")


# --------------------------------------------------------------------------------------------------------
# Loading


def _to_image(rgb: np.ndarray, depth: np.ndarray) -> Tensor:
    """Encoder input ``[N, 4, H, W]`` float32 with the convention of ``observations_to_image``."""
    from autonav.policy.agent import observations_to_image

    return observations_to_image({"rgb": rgb, "depth": depth})


@dataclass(frozen=True)
class MultiGoalDemo:
    """One demonstration. Model inputs and targets are tensors; poses and distances are numpy metadata.

    The images are kept compact (uint8 RGB, float16 depth); :attr:`frames` and :attr:`goal_frames` build the
    float32 encoder input on each access rather than holding it (4-8x the memory).
    """

    demo_id: int
    scene: int
    rgb: np.ndarray
    """[T, H, W, 3] uint8."""
    depth: np.ndarray
    """[T, H, W, 1] float16 in [0, 1]."""
    actions: Tensor
    """[T] int64: the expert's action (the imitation target; STOP = 3 ends each goal)."""
    labels: Tensor
    """[T, 4] float32: the expert's soft labels."""
    executed: Tensor
    """[T] int64: the action actually taken (the previous-action input of the next step)."""
    goal_index: Tensor
    """[T] int64: which goal each step searches."""
    poses: np.ndarray
    """[T, 3] float64 ``(x, y, yaw)``."""
    geodesic: np.ndarray
    """[T] float32 geodesic distance to the current goal."""
    goal_rgb: np.ndarray
    """[G, H, W, 3] uint8 goal pictures."""
    goal_depth: np.ndarray
    """[G, H, W, 1] float16 goal depth."""
    goal_poses: np.ndarray
    """[G, 3] goal position and picture yaw."""
    start_poses: np.ndarray
    """[G, 3] pose where each goal's search began (the previous goal's STOP pose)."""
    start_geodesic: np.ndarray
    """[G] geodesic distance from ``start_poses`` to the goal."""
    bands: tuple[str, ...]
    reached: np.ndarray
    """[G] bool."""
    goal_steps: np.ndarray
    """[G] steps spent on each goal (they sum to T)."""

    @property
    def frames(self) -> Tensor:
        """[T, 4, H, W] float32: RGB / 255 and depth, as ``observations_to_image`` gives the encoder."""
        return _to_image(self.rgb, self.depth)

    @property
    def goal_frames(self) -> Tensor:
        """[G, 4, H, W] float32 goal pictures, same convention as :attr:`frames`."""
        return _to_image(self.goal_rgb, self.goal_depth)

    @property
    def num_goals(self) -> int:
        return len(self.goal_poses)

    def __len__(self) -> int:
        return int(self.actions.shape[0])


@dataclass(frozen=True)
class MultiGoalDemoSet:
    """The demonstrations of a store, in demo-id order, with the store's provenance."""

    demos: list[MultiGoalDemo]
    provenance: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.demos)

    def __getitem__(self, i: int) -> MultiGoalDemo:
        return self.demos[i]

    def __iter__(self) -> Iterator[MultiGoalDemo]:
        return iter(self.demos)

    @property
    def scenes(self) -> np.ndarray:
        return np.asarray([d.scene for d in self.demos], dtype=np.int64)

    @property
    def num_frames(self) -> int:
        return sum(len(d) for d in self.demos)

    def subset(self, indices: Sequence[int]) -> MultiGoalDemoSet:
        return MultiGoalDemoSet([self.demos[i] for i in indices], self.provenance)

    def split(self, val_fraction: float, seed: int) -> tuple[MultiGoalDemoSet, MultiGoalDemoSet]:
        """(train, val), disjoint by demonstration; at least one demonstration on each side."""
        if not 0.0 < val_fraction < 1.0:
            raise ConfigError(f"val_fraction: expected in (0, 1), got {val_fraction}")
        if len(self) < 2:
            raise EpisodeError(f"split: needs at least 2 demonstrations, have {len(self)}")
        rng = np.random.default_rng([seed, 7])
        n_val = min(len(self) - 1, max(1, round(val_fraction * len(self))))
        val = set(rng.permutation(len(self))[:n_val].tolist())
        return (self.subset([i for i in range(len(self)) if i not in val]),
                self.subset(sorted(val)))


def load_multigoal_demos(path: str | Path) -> MultiGoalDemoSet:
    """Read a complete multi-goal store into memory (``EpisodeError`` on a torn or inconsistent shard)."""
    store = FrameShards(path)
    if store.provenance.get("kind") != KIND:
        raise ConfigError(f"{store.root / INDEX_NAME}: not a multi-goal demonstration store "
                          f"(kind {store.provenance.get('kind')!r})")
    demos: list[MultiGoalDemo] = []
    for i, entry in enumerate(store.index["shards"]):
        steps = store.load_shard(i)
        goals_path = store.root / str(entry.get("goals_file", ""))
        try:
            with np.load(goals_path, allow_pickle=False) as npz:
                goals = {k: npz[k] for k in npz.files}
        except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
            raise ConfigError(f"{goals_path}: unreadable goals file ({type(err).__name__})") from None
        demo = steps["demo"]
        cuts = np.flatnonzero(np.diff(demo) != 0) + 1
        for lo, hi in zip([0, *cuts.tolist()], [*cuts.tolist(), len(demo)]):
            demos.append(_demo_from_rows(steps, goals, lo, hi, goals_path))
    demos.sort(key=lambda d: d.demo_id)
    return MultiGoalDemoSet(demos, store.provenance)


def _demo_from_rows(steps: dict[str, np.ndarray], goals: dict[str, np.ndarray], lo: int, hi: int,
                    where: Path) -> MultiGoalDemo:
    demo_id = int(steps["demo"][lo])
    if steps["step"][lo] != 0 or not np.array_equal(steps["step"][lo:hi], np.arange(hi - lo)):
        raise EpisodeError(f"{where.parent}: demonstration {demo_id} is partial or out of order")
    rows = np.flatnonzero(goals["demo"] == demo_id)
    rows = rows[np.argsort(goals["goal_index"][rows], kind="stable")]
    goal_index = steps["goal_index"][lo:hi]
    if len(rows) != int(goal_index.max()) + 1 or not np.array_equal(goals["goal_index"][rows], np.arange(len(rows))):
        raise EpisodeError(f"{where}: goals of demonstration {demo_id} do not match its steps")
    return MultiGoalDemo(
        demo_id=demo_id,
        scene=int(steps["scene"][lo]),
        rgb=steps["rgb"][lo:hi],
        depth=steps["depth"][lo:hi],
        actions=torch.from_numpy(steps["action"][lo:hi].astype(np.int64)),
        labels=torch.from_numpy(steps["label"][lo:hi].astype(np.float32)),
        executed=torch.from_numpy(steps["executed"][lo:hi].astype(np.int64)),
        goal_index=torch.from_numpy(goal_index.astype(np.int64)),
        poses=steps["pose"][lo:hi],
        geodesic=steps["geodesic"][lo:hi],
        goal_rgb=goals["goal_rgb"][rows],
        goal_depth=goals["goal_depth"][rows],
        goal_poses=goals["goal_pose"][rows],
        start_poses=goals["start_pose"][rows],
        start_geodesic=goals["start_geodesic"][rows],
        bands=tuple(BAND_NAMES[int(b)] for b in goals["band"][rows]),
        reached=goals["reached"][rows],
        goal_steps=goals["steps"][rows],
    )
