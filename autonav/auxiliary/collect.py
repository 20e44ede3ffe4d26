"""Collect RGB-D frames with normals and actions from the simulator into a shard store.

Trajectories mix two behaviours, chosen per episode: the shortest-path expert towards a random goal (views
a navigating agent sees) and a random walk (views the expert never sees: facing walls, turning in
corners, colliding). Each frame stores what the auxiliary tasks need:

========== ======================= ==============================================================
field      per-frame dtype / shape meaning
========== ======================= ==============================================================
rgb        uint8 (H, W, 3)         camera image
depth      float16 (H, W)          metres, clipped at the far plane
normals    float16 (H, W, 3)       camera-frame unit normals (``normals_from_depth``)
action     int8                    action taken from the previous frame to this one; -1 at a start
episode_start bool                 first frame of an episode (the pair before it is not a step)
collided   bool                    the step into this frame collided
expert     bool                    the episode follows the expert (else a random walk)
episode    int32                   episode id, unique within the store
scene      int32                   scene seed
pose       float32 (3,)            agent (x, y, yaw) at this frame
========== ======================= ==============================================================

Shard ``j`` depends only on ``(seed, j)`` and its scene, never on the number of workers or on which
worker made it, so a collection can be resumed shard by shard and reproduces bit for bit. Every shard
starts with a new episode (the last episode of a shard is cut at the shard's end).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autonav.config import ConfigValueError, bounded, check_bounds
from autonav.data.collect import ShardJob, collect_shards, shard_file
from autonav.errors import ConfigError
from autonav.sim.agent import Action, AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.normals import normals_from_depth
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.worker_cache import close_worker_simulator, worker_simulator
from autonav.sim.splits import SPLITS, scene_seeds
from autonav.utils.json_data import json_plain

COLLECTION_VERSION = 1
RANDOM_WALK_PROBS = (0.5, 0.25, 0.25)
"""P(MOVE_FORWARD), P(TURN_LEFT), P(TURN_RIGHT) of the random walk."""


@dataclass(frozen=True)
class CollectionSettings:
    """Behaviour knobs of a collection (all recorded in the index provenance)."""

    shard_frames: int = bounded(256, ge=1)
    """Frames per shard (the last shard may be shorter)."""
    expert_fraction: float = bounded(0.5, ge=0.0, le=1.0)
    """Probability that an episode follows the shortest-path expert rather than a random walk."""
    random_walk_steps: tuple[int, int] = (16, 64)
    """Random-walk episode length range [low, high) in steps."""
    expert_max_steps: int = 200
    """An expert episode ends at STOP (goal reached) or after this many steps."""
    goal_radius: float = 0.2
    """Goal radius given to the expert, metres."""
    min_goal_distance: float = 1.0
    """Expert goals are redrawn until they are at least this far (geodesic) from the start."""

    def __post_init__(self) -> None:
        check_bounds(self)
        low, high = self.random_walk_steps
        if not 1 <= low < high:
            raise ConfigValueError("random_walk_steps", f"expected 1 <= low < high, got {self.random_walk_steps}")


@dataclass(frozen=True)
class _Work:
    """What the worker needs for one shard besides its number and frame count (``ShardJob.work``)."""

    scene: int
    seed: int
    sim: dict[str, Any]
    settings: dict[str, Any]




def _pick_goal(sim: Simulator, start: tuple[float, float], rng: np.random.Generator,
               min_distance: float) -> tuple[float, float] | None:
    for _ in range(20):
        goal = sim.sample_navigable_point(rng)
        d = sim.geodesic_distance(start, goal)
        if math.isfinite(d) and d >= min_distance:
            return goal
    return None


def _collect_shard(job: ShardJob) -> dict[str, np.ndarray]:
    """Generate one shard's arrays (runs in a worker process; :func:`collect_shards` writes them)."""
    work: _Work = job.work
    assert job.frames is not None
    settings = CollectionSettings(**{**work.settings, "random_walk_steps": tuple(work.settings["random_walk_steps"])})
    sim = worker_simulator(work.scene, work.sim)
    hfov = float(work.sim["hfov"])
    rng = np.random.default_rng(np.random.SeedSequence([work.seed, job.shard]))
    rows: dict[str, list[Any]] = {k: [] for k in ("rgb", "depth", "normals", "action", "episode_start",
                                                    "collided", "expert", "episode", "pose")}
    episode_id = job.shard * 100_000

    def record(action: int, start: bool, collided: bool, expert: bool) -> None:
        frame = sim.render()
        depth = np.asarray(frame.depth, dtype=np.float32)
        s = sim.state
        rows["rgb"].append(np.asarray(frame.rgb, dtype=np.uint8))
        rows["depth"].append(depth.astype(np.float16))
        rows["normals"].append(normals_from_depth(depth, hfov).astype(np.float16))
        rows["action"].append(action)
        rows["episode_start"].append(start)
        rows["collided"].append(collided)
        rows["expert"].append(expert)
        rows["episode"].append(episode_id)
        rows["pose"].append((s.x, s.y, s.yaw))

    while len(rows["rgb"]) < job.frames:
        start_xy = sim.sample_navigable_point(rng)
        sim.set_state(AgentState(float(start_xy[0]), float(start_xy[1]), float(rng.uniform(-math.pi, math.pi))))
        use_expert = bool(rng.random() < settings.expert_fraction)
        expert = None
        if use_expert:
            goal = _pick_goal(sim, start_xy, rng, settings.min_goal_distance)
            if goal is None:
                use_expert = False
            else:
                expert = ShortestPathExpert(sim, goal, settings.goal_radius)
        max_steps = (settings.expert_max_steps if use_expert
                     else int(rng.integers(*settings.random_walk_steps)))
        record(-1, True, False, use_expert)
        for _ in range(max_steps):
            if len(rows["rgb"]) >= job.frames:
                break
            if expert is not None:
                action = int(expert.action(sim.state))
                if action == int(Action.STOP):
                    break
            else:
                action = int(rng.choice(3, p=RANDOM_WALK_PROBS))
            collided = bool(sim.step(Action(action)))
            record(action, False, collided, use_expert)
        episode_id += 1

    n = job.frames
    arrays = {
        "rgb": np.stack(rows["rgb"][:n]),
        "depth": np.stack(rows["depth"][:n]),
        "normals": np.stack(rows["normals"][:n]),
        "action": np.asarray(rows["action"][:n], dtype=np.int8),
        "episode_start": np.asarray(rows["episode_start"][:n], dtype=bool),
        "collided": np.asarray(rows["collided"][:n], dtype=bool),
        "expert": np.asarray(rows["expert"][:n], dtype=bool),
        "episode": np.asarray(rows["episode"][:n], dtype=np.int32),
        "scene": np.full(n, work.scene, dtype=np.int32),
        "pose": np.asarray(rows["pose"][:n], dtype=np.float32),
    }
    return arrays


def _summarise(job: ShardJob, arrays: Sequence[dict[str, np.ndarray]]) -> dict[str, Any]:
    """The shard's index entry beyond ``file`` and ``frames``: its scene and summary statistics."""
    return {"scene": job.work.scene, "stats": _shard_stats(arrays[-1], float(job.work.sim["far"]))}


def _shard_stats(arrays: dict[str, np.ndarray], far: float) -> dict[str, float]:
    depth = arrays["depth"].astype(np.float64)
    valid = np.isfinite(depth) & (depth > 0) & (depth < far)
    actions = arrays["action"]
    return {
        "depth_sum": float(depth[valid].sum()),
        "depth_count": float(valid.sum()),
        "expert_frames": float(arrays["expert"].sum()),
        **{f"action_{i}": float((actions == i).sum()) for i in range(3)},
    }


def collect_frames(
    out_dir: str | Path,
    split: str,
    num_scenes: int,
    frames: int,
    image_size: int | Sequence[int],
    workers: int = 2,
    seed: int = 0,
    *,
    settings: CollectionSettings | None = None,
    sim_config: SimConfig | None = None,
    progress: bool = True,
    resume: bool = True,
) -> Path:
    """Collect ``frames`` frames from the first ``num_scenes`` scenes of ``split`` into ``out_dir``; returns it.

    Reuse (the rule of :mod:`autonav.data.collect`): if ``out_dir`` holds a complete index made with the
    same arguments, nothing is collected; a partial one (interrupted run) is resumed, keeping the shards
    already written (``resume=False`` refuses it instead). An index made with other arguments is an error
    (pick another folder). ``workers`` > 1 runs that many processes, each with one simulator; 0 or 1
    collects in this process. ``image_size`` is ``S`` or ``(H, W)``.
    """
    settings = settings or CollectionSettings()
    if split not in SPLITS:
        raise ConfigError(f"split: unknown split {split!r} (known: {', '.join(SPLITS)})")
    if num_scenes < 1 or frames < 1:
        raise ConfigError(f"num_scenes and frames must be >= 1, got {num_scenes} and {frames}")
    size = (int(image_size), int(image_size)) if isinstance(image_size, int) else tuple(int(v) for v in image_size)
    if len(size) != 2 or min(size) < 1:
        raise ConfigError(f"image_size: expected S or (H, W), got {image_size!r}")
    sim_cfg = dataclasses.replace(sim_config or SimConfig(), height=size[0], width=size[1])
    sim_dict = dataclasses.asdict(sim_cfg)
    scenes = scene_seeds(split, num_scenes)
    num_shards = math.ceil(frames / settings.shard_frames)
    counts = [settings.shard_frames] * (num_shards - 1) + [frames - settings.shard_frames * (num_shards - 1)]
    shard_scene = [scenes[j * len(scenes) // num_shards] for j in range(num_shards)]  # scene-major blocks
    provenance = json_plain({
        "kind": "auxiliary-frames", "version": COLLECTION_VERSION, "split": split, "num_scenes": num_scenes,
        "scenes": scenes, "frames": frames, "image_size": list(size), "seed": seed,
        "settings": dataclasses.asdict(settings), "sim": sim_dict,
    })
    work = {scene: _Work(scene, seed, sim_dict, dataclasses.asdict(settings)) for scene in set(shard_scene)}
    jobs = [ShardJob(j, (shard_file(j),), work[shard_scene[j]], counts[j]) for j in range(num_shards)]
    collect_shards(out_dir, jobs, provenance, _collect_shard, summarise=_summarise, cleanup=close_worker_simulator,
                   image_size=size, workers=workers, resume=resume, progress=progress, desc=f"collect {split}",
                   unit="frame")
    return Path(out_dir)
