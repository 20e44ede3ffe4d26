"""Observation triplets (anchor, positive, negative) from the simulator, for training the localisation net.

One triplet, in one scene:

* **anchor** -- a uniform navigable position (largest free region) with a uniform heading;
* **positive** -- a free position within ``positive_distance`` metres *geodesic* of the anchor, in straight
  line of sight of it on the occupancy grid, with a heading within ``+-positive_yaw`` degrees of the
  anchor's: the two cameras look at much the same place;
* **negative** -- a navigable position of the *same* scene (a hard negative: same textures and layout
  style) farther than ``negative_distance`` metres geodesic from the anchor, with a uniform heading.
  Visibility is not used for negatives (kept simple on purpose): far along the floor is "not close".

Positions are drawn by rejection; an anchor whose positive or negative cannot be found within a few tries
(a dead-end pocket, a small scene) is redrawn. Geodesic distances come from the anchor's distance field.

Stored fields, one row per triplet (``<role>`` is ``anchor``, ``positive``, ``negative``):

================== ================= =================================================================
field              dtype / shape     meaning
================== ================= =================================================================
<role>_rgb         uint8 (H, W, 3)   camera image
<role>_depth       float16 (H, W)    depth / far clipped to [0, 1] -- the env's depth sensor
<role>_pose        float32 (3,)      camera pose (x, y, yaw)
scene_seed         int32             scene of the triplet
positive_geodesic  float32           geodesic anchor-positive distance, metres
negative_geodesic  float32           geodesic anchor-negative distance, metres
================== ================= =================================================================

so ``observations_to_image({"rgb": <role>_rgb, "depth": <role>_depth[..., None]})`` is the encoder input.

Every scene gets ``triplets // scenes`` triplets (the first ``triplets % scenes`` scenes one more), cut into
shards of at most ``triplets_per_shard``; a shard belongs to one scene and depends only on
``(seed, shard number)``, never on the number of workers, so a collection resumes shard by shard and
reproduces bit for bit (as :mod:`autonav.auxiliary.collect` does for Stage 1 frames).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autonav.config import ConfigValueError, bounded, check_bounds, seed_field
from autonav.data.collect import ShardJob, collect_shards, shard_file
from autonav.data.shards import FrameShards
from autonav.errors import ConfigError
from autonav.sim.agent import AgentState, wrap_angle
from autonav.sim.occupancy import OccupancyGrid
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.worker_cache import close_worker_simulator, worker_simulator
from autonav.sim.splits import SPLITS, scene_seeds
from autonav.utils.json_data import json_plain

TRIPLET_VERSION = 1
ROLES = ("anchor", "positive", "negative")
_POSITIVE_TRIES = 32
_NEGATIVE_TRIES = 64
_ANCHOR_TRIES = 200


@dataclass
class PairConfig:
    """What to sample: how many triplets from which scenes, and what counts as close / far."""

    scenes: int = bounded(8, ge=1)
    """Number of scenes, the first ones of ``split``."""
    triplets: int = 1024
    """Triplets in total, spread evenly over the scenes."""
    split: str = "train"
    """Scene split: ``train``, ``val`` or ``test``."""
    positive_distance: float = bounded(1.0, gt=0.0)
    """A positive lies at most this far (geodesic, metres) from its anchor."""
    positive_yaw: float = bounded(45.0, ge=0.0, le=180.0)
    """A positive's heading differs from the anchor's by at most this many degrees."""
    negative_distance: float = 3.0
    """A negative lies farther than this (geodesic, metres) from its anchor."""
    workers: int = bounded(2, ge=0)
    """Collection processes (one simulator each); 0 or 1 collects in this process."""
    triplets_per_shard: int = bounded(128, ge=1)
    """Largest shard; each scene's triplets are cut into shards of at most this many."""
    seed: int = seed_field()
    """Seeds every draw; shard ``j`` depends only on ``(seed, j)``."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.split not in SPLITS:
            raise ConfigValueError("split", f"expected one of {list(SPLITS)}, got {self.split!r}")
        if self.scenes > len(SPLITS[self.split]):
            raise ConfigValueError("scenes", f"expected an int in [1, {len(SPLITS[self.split])}], got {self.scenes}")
        if self.triplets < self.scenes:
            raise ConfigValueError("triplets", f"expected >= scenes ({self.scenes}), got {self.triplets}")
        if not self.negative_distance > self.positive_distance:
            raise ConfigValueError("negative_distance", f"expected > positive_distance ({self.positive_distance}), "
                                   f"got {self.negative_distance}")


@dataclass(frozen=True)
class Triplet:
    """Three camera poses of one scene and their geodesic distances to the anchor."""

    anchor: AgentState
    positive: AgentState
    negative: AgentState
    positive_geodesic: float
    negative_geodesic: float


def line_of_sight(grid: OccupancyGrid, a: tuple[float, float], b: tuple[float, float]) -> bool:
    """True when the straight segment a-b stays in free cells (sampled every half cell).

    The grid is inflated by the agent radius, so this is slightly stricter than optical visibility: a
    segment grazing a wall corner counts as blocked.
    """
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    n = max(2, math.ceil(length / (0.5 * grid.resolution)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    points = np.asarray(a, dtype=np.float64)[None, :] * (1.0 - t) + np.asarray(b, dtype=np.float64)[None, :] * t
    return bool(grid.are_free(points).all())


def sample_triplet(sim: Simulator, rng: np.random.Generator, config: PairConfig) -> Triplet:
    """One triplet of ``sim``'s scene by the rules of the module docstring (ConfigError if none is found)."""
    max_yaw = math.radians(config.positive_yaw)
    for _ in range(_ANCHOR_TRIES):
        ax, ay = sim.sample_navigable_point(rng)
        anchor = AgentState(ax, ay, float(rng.uniform(-math.pi, math.pi)))
        positive = _sample_positive(sim, rng, anchor, config.positive_distance, max_yaw)
        if positive is None:
            continue
        negative = _sample_negative(sim, rng, anchor, config.negative_distance)
        if negative is None:
            continue
        (pos, d_pos), (neg, d_neg) = positive, negative
        return Triplet(anchor, pos, neg, d_pos, d_neg)
    raise ConfigError(f"scene {sim.scene.seed}: no triplet found in {_ANCHOR_TRIES} anchors (negative_distance "
                      f"{config.negative_distance} m may exceed the scene's size)")


def _sample_positive(sim: Simulator, rng: np.random.Generator, anchor: AgentState, radius: float,
                     max_yaw: float) -> tuple[AgentState, float] | None:
    for _ in range(_POSITIVE_TRIES):
        r = radius * math.sqrt(float(rng.random()))  # uniform over the disc
        theta = float(rng.uniform(-math.pi, math.pi))
        xy = (anchor.x + r * math.cos(theta), anchor.y + r * math.sin(theta))
        if not sim.grid.is_free(xy) or not line_of_sight(sim.grid, anchor.position, xy):
            continue
        d = sim.geodesic_distance(xy, anchor.position)
        if math.isfinite(d) and d <= radius:
            yaw = wrap_angle(anchor.yaw + float(rng.uniform(-max_yaw, max_yaw)))
            return AgentState(float(xy[0]), float(xy[1]), yaw), d
    return None


def _sample_negative(sim: Simulator, rng: np.random.Generator, anchor: AgentState,
                     min_distance: float) -> tuple[AgentState, float] | None:
    for _ in range(_NEGATIVE_TRIES):
        xy = sim.sample_navigable_point(rng)
        d = sim.geodesic_distance(xy, anchor.position)
        if math.isfinite(d) and d > min_distance:
            return AgentState(xy[0], xy[1], float(rng.uniform(-math.pi, math.pi))), d
    return None


# -- collection ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Work:
    """What the worker needs for one shard besides its number and size (``ShardJob.work``)."""

    scene: int
    sim: dict[str, Any]
    pairs: dict[str, Any]




def _collect_shard(job: ShardJob) -> dict[str, np.ndarray]:
    """Sample and render one shard's arrays (runs in a worker process; :func:`collect_shards` writes them)."""
    work: _Work = job.work
    assert job.frames is not None
    config = PairConfig(**work.pairs)
    sim = worker_simulator(work.scene, work.sim)
    far = float(work.sim["far"])
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, job.shard]))
    rows: dict[str, list[Any]] = {}
    for _ in range(job.frames):
        triplet = sample_triplet(sim, rng, config)
        for role in ROLES:
            state: AgentState = getattr(triplet, role)
            frame = sim.render_at(state)
            depth = np.clip(np.asarray(frame.depth, dtype=np.float32) / far, 0.0, 1.0)  # the env's depth sensor
            rows.setdefault(f"{role}_rgb", []).append(np.asarray(frame.rgb, dtype=np.uint8))
            rows.setdefault(f"{role}_depth", []).append(depth.astype(np.float16))
            rows.setdefault(f"{role}_pose", []).append((state.x, state.y, state.yaw))
        rows.setdefault("positive_geodesic", []).append(triplet.positive_geodesic)
        rows.setdefault("negative_geodesic", []).append(triplet.negative_geodesic)
    arrays: dict[str, np.ndarray] = {}
    for role in ROLES:
        arrays[f"{role}_rgb"] = np.stack(rows[f"{role}_rgb"])
        arrays[f"{role}_depth"] = np.stack(rows[f"{role}_depth"])
        arrays[f"{role}_pose"] = np.asarray(rows[f"{role}_pose"], dtype=np.float32)
    arrays["scene_seed"] = np.full(job.frames, work.scene, dtype=np.int32)
    arrays["positive_geodesic"] = np.asarray(rows["positive_geodesic"], dtype=np.float32)
    arrays["negative_geodesic"] = np.asarray(rows["negative_geodesic"], dtype=np.float32)
    return arrays


def _summarise(job: ShardJob, files: Sequence[dict[str, np.ndarray]]) -> dict[str, Any]:
    """The shard's index entry beyond ``file`` and ``frames``: its scene and the geodesic sums."""
    arrays = files[-1]
    stats = {"positive_geodesic_sum": float(arrays["positive_geodesic"].astype(np.float64).sum()),
             "negative_geodesic_sum": float(arrays["negative_geodesic"].astype(np.float64).sum())}
    return {"scene": job.work.scene, "stats": stats}


def plan_shards(config: PairConfig) -> list[tuple[int, int]]:
    """``(scene seed, triplets)`` of every shard, scene by scene (see the module docstring)."""
    scenes = scene_seeds(config.split, config.scenes)
    base, extra = divmod(config.triplets, config.scenes)
    plan: list[tuple[int, int]] = []
    for k, scene in enumerate(scenes):
        count = base + (1 if k < extra else 0)
        for start in range(0, count, config.triplets_per_shard):
            plan.append((scene, min(config.triplets_per_shard, count - start)))
    return plan


def collect_triplets(
    config: PairConfig,
    sim_config: SimConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
) -> FrameShards:
    """Collect ``config.triplets`` rendered triplets into the shard store ``out_dir`` and open it.

    The rule of :mod:`autonav.data.collect`: a complete store made with the same settings is reused;
    ``resume=True`` finishes a partial one, keeping the shards already written (``resume=False`` refuses
    it); a store made with other settings is a ConfigError. ``config.workers`` > 1 runs that many spawned
    processes. The image size is ``sim_config``'s ``height x width``.
    """
    sim_dict = dataclasses.asdict(sim_config)
    pairs_dict = dataclasses.asdict(config)
    settings = {k: v for k, v in pairs_dict.items() if k != "workers"}  # workers do not change the data
    plan = plan_shards(config)
    size = (sim_config.height, sim_config.width)
    provenance = json_plain({
        "kind": "localization-triplets", "version": TRIPLET_VERSION, "pairs": settings,
        "scenes": scene_seeds(config.split, config.scenes), "image_size": list(size), "sim": sim_dict,
    })
    work = {scene: _Work(scene, sim_dict, pairs_dict) for scene, _ in plan}
    jobs = [ShardJob(j, (shard_file(j),), work[scene], n) for j, (scene, n) in enumerate(plan)]
    return collect_shards(out_dir, jobs, provenance, _collect_shard, summarise=_summarise,
                          cleanup=close_worker_simulator, image_size=size, workers=config.workers, resume=resume,
                          progress=progress, desc=f"triplets {config.split}", unit="triplet")
