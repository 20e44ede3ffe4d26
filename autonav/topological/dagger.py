"""DAgger for the topological agent's imitation (Ross et al. 2011; the GRU agent's is :mod:`autonav.retrain.dagger`).

The imitation stage only ever sees the expert's multi-goal searches, so the first wrong turn takes the agent
somewhere its demonstrations never went. A round ``i`` here:

1. plays ``demos`` multi-goal searches with the mixture ``beta_i * expert + (1 - beta_i) * learner`` (per
   step: with probability ``beta_i`` the expert's action is executed, otherwise the learner's), drawn like
   :func:`autonav.topological.demos.demonstrate` draws its own: a random start, then ``goals_per_demo`` goals
   one after the other, each starting from where the last search ended. The graph memory and the GRU state
   carry over from goal to goal, exactly as :class:`~autonav.topological.imitation.ImitationTrainer` replays
   them, so a round's data is what that trainer expects;
2. labels every visited state with the shortest-path expert's action toward the current goal (STOP inside
   ``stop_distance``); the expert works from any free pose;
3. aggregates it with the imitation demonstrations and every earlier round;
4. retrains the navigation module (warm-started) on the aggregate with the imitation trainer.

A goal's search ends when the executed action is STOP (the goal is reached if that happens within the
ImageNav success radius; otherwise the rollout ends, as an ImageNav episode would) or after
``max_steps_per_goal`` steps (the rollout ends). Rollouts store what the navigation module reads - the
frozen F_vis features and F_CNN embeddings, computed once while acting - as
:class:`~autonav.topological.imitation.EncodedDemo` records.

Collection runs in spawned worker processes (one torch thread each), one shard of rollouts per job; a shard
is written atomically and an interrupted round resumes shard by shard. The round's index records the digest
of the collecting agent, and data another policy collected is refused. Rollout ``k`` of round ``i``
depends only on ``(seed, i, k)`` and its scene, never on the worker layout.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.config import to_dict
from autonav.data.shards import read_index
from autonav.errors import ConfigError
from autonav.policy import NO_ACTION, observations_to_image
from autonav.retrain.rounds import collect_round_shards, mixing_rate, run_shard_jobs, weights_digest
from autonav.sim.agent import Action, AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import scene_seeds
from autonav.sim.worker_cache import close_worker_simulator, worker_simulator
from autonav.topological.agent import TopologicalAgent
from autonav.topological.checkpoint import load_topological_agent
from autonav.topological.config import TopologicalDaggerConfig
from autonav.topological.demos import _view, sample_next_goal
from autonav.topological.imitation import EncodedDemo
from autonav.topological.memory import GraphMemory
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.json_data import json_plain
from autonav.utils.workers import ignore_sigint

KIND = "topological-dagger"
ROLLOUTS_PER_SHARD = 8
OUTCOMES: tuple[str, ...] = ("goals_reached", "goals_tried", "steps", "expert_share")
"""Per-rollout columns of a shard's outcome table: how the mixture did in closed loop."""
_SEED_SALT = 104_729  # keeps DAgger's draws apart from the demonstrations' (same run seed)


def agent_digest(agent: TopologicalAgent) -> str:
    """Digest of the weights the agent acts with (perception and navigation module)."""
    return weights_digest(agent.encoder, agent.policy)


@dataclass(frozen=True)
class RolloutSpec:
    """What every rollout of one round shares (plain data, so it travels to spawned workers)."""

    round_index: int
    beta: float
    seed: int
    goals_per_demo: int
    bands: tuple[str, ...]
    stop_distance: float
    success_distance: float
    max_steps_per_goal: int
    temperature: float


@dataclass
class Rollout:
    """One mixture rollout: what the imitation trainer reads, how it went, and where it went."""

    demo: EncodedDemo
    outcome: dict[str, float]
    """Goals reached and tried, steps, and the share of executed actions that were the expert's."""
    poses: np.ndarray
    """[T, 3] ``(x, y, yaw)`` where each step's observation was taken."""
    goals: np.ndarray
    """[G, 2] goal positions."""


@torch.no_grad()
def rollout(sim: Simulator, agent: TopologicalAgent, spec: RolloutSpec, rollout_id: int) -> Rollout:
    """One multi-goal mixture rollout in ``sim``'s scene, with expert labels at every visited state."""
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, _SEED_SALT, spec.round_index, rollout_id]))
    generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
    policy = agent.policy
    x, y = sim.sample_navigable_point(rng)
    sim.set_state(AgentState(x, y, float(rng.uniform(-math.pi, math.pi))))
    memory = (GraphMemory(1, policy.capacity, policy.embed_dim, agent.threshold) if agent.use_memory else None)
    hidden = policy.initial_hidden(1)
    prev = torch.tensor([NO_ACTION])
    rows: dict[str, list[Any]] = {k: [] for k in ("features", "embeddings", "goal_index", "actions", "executed")}
    goal_features, goal_embeddings, poses, goals = [], [], [], []
    reached_goals, expert_steps, step = 0, 0, 0
    rgb, depth = _view(sim, None, panorama=False)
    for g in range(spec.goals_per_demo):
        goal_xy, _ = sample_next_goal(sim, sim.state.position, rng, spec.bands)
        goal_pose = AgentState(goal_xy[0], goal_xy[1], float(rng.uniform(-math.pi, math.pi)))
        goals.append(goal_xy)
        goal_image = observations_to_image(dict(zip(("rgb", "depth"), _view(sim, goal_pose, panorama=False))))
        s_goal, e_goal = agent.visual_features(goal_image), agent.embeddings(goal_image)
        goal_features.append(s_goal[0])
        goal_embeddings.append(e_goal[0])
        expert = ShortestPathExpert(sim, goal_xy, spec.stop_distance, with_stop=True)
        reached = False
        for _ in range(spec.max_steps_per_goal):
            image = observations_to_image({"rgb": rgb, "depth": depth})
            s_t, e_t = agent.visual_features(image), agent.embeddings(image)
            snapshot = None
            if memory is not None:
                memory.reset(torch.tensor([step == 0]))
                memory.update(e_t, agent._similarity)
                snapshot = memory.snapshot()
            context = policy.pack_context(s_goal, e_goal, snapshot)
            masks = torch.tensor([0.0 if step == 0 else 1.0])
            out = policy.act(s_t, context, prev, hidden, masks, deterministic=spec.temperature == 0,
                             generator=generator, temperature=spec.temperature or 1.0)
            hidden = out.hidden
            label = expert.action(sim.state)
            use_expert = bool(rng.random() < spec.beta)
            executed = int(label) if use_expert else int(out.action[0])
            expert_steps += int(use_expert or executed == int(label))
            poses.append((sim.state.x, sim.state.y, sim.state.yaw))
            rows["features"].append(s_t[0])
            rows["embeddings"].append(e_t[0])
            rows["goal_index"].append(g)
            rows["actions"].append(int(label))
            rows["executed"].append(executed)
            prev = torch.tensor([executed])
            step += 1
            if executed == Action.STOP:
                reached = expert.distance(sim.state.position) < spec.success_distance
                break  # the next goal starts from this very pose, with this view
            sim.step(executed)
            rgb, depth = _view(sim, None, panorama=False)
        reached_goals += int(reached)
        if not reached:
            break
    demo = EncodedDemo(
        features=torch.stack(rows["features"]), embeddings=torch.stack(rows["embeddings"]),
        goal_features=torch.stack(goal_features), goal_embeddings=torch.stack(goal_embeddings),
        goal_index=torch.tensor(rows["goal_index"], dtype=torch.long),
        actions=torch.tensor(rows["actions"], dtype=torch.long),
        executed=torch.tensor(rows["executed"], dtype=torch.long))
    outcome = {"goals_reached": float(reached_goals), "goals_tried": float(len(goal_features)), "steps": float(step),
               "expert_share": expert_steps / max(step, 1)}
    return Rollout(demo, outcome, np.asarray(poses, dtype=np.float64), np.asarray(goals, dtype=np.float64))


# ------------------------------------------------------------------------------------------------ workers
_WORKER: dict[str, Any] = {}


@dataclass(frozen=True)
class ShardJob:
    """One worker job: play rollouts ``ids`` (in ``scenes``) with the collector and write them to ``path``."""

    path: str
    ids: list[int]
    scenes: list[int]
    agent_path: str
    agent_digest: str
    spec: RolloutSpec
    sim: dict[str, Any]
    threads: int = 1


def _worker_agent(path: str, digest: str) -> TopologicalAgent:
    if _WORKER.get("digest") != digest:
        agent = load_topological_agent(path).agent
        if agent_digest(agent) != digest:
            raise ConfigError(f"{path}: the collecting agent changed under a running round; use another --out")
        _WORKER.update(digest=digest, agent=agent)
    return _WORKER["agent"]


def _collect_shard(job: ShardJob) -> int:
    """Worker: play the shard's rollouts and write them atomically; returns the number of rollouts."""
    torch.set_num_threads(job.threads)
    agent = _worker_agent(job.agent_path, job.agent_digest)
    demos, outcomes, poses = [], [], []
    for rollout_id, scene in zip(job.ids, job.scenes):
        played = rollout(worker_simulator(scene, job.sim), agent, job.spec, rollout_id)
        demos.append(dataclasses.asdict(played.demo))
        outcomes.append([played.outcome[k] for k in OUTCOMES])
        poses.append(torch.from_numpy(played.poses))
    save_checkpoint(job.path, {"kind": KIND, "ids": list(job.ids), "demos": demos, "poses": poses,
                               "outcomes": torch.tensor(outcomes, dtype=torch.float64)})
    return len(job.ids)


def _shard_whole(path: Path) -> bool:
    """Is the shard at ``path`` whole and one of this module's (a torn or foreign file is made again)?"""
    try:
        return load_checkpoint(path).get("kind") == KIND
    except Exception:  # torn: make it again  # noqa: BLE001
        return False


def collect_round(
    data_dir: Path, config: TopologicalDaggerConfig, spec: RolloutSpec, collector_path: Path, digest: str,
    sim: SimConfig, progress: bool | Callable[[int, int], None] | None = None,
) -> Path:
    """Collect (or finish collecting) one round into ``data_dir``; refuse data another policy collected
    (:func:`autonav.retrain.rounds.collect_round_shards`)."""
    provenance = json_plain({"kind": KIND, "collector_digest": digest, "rollouts": config.demos,
                             "scenes": config.scenes, **dataclasses.asdict(spec), "sim": to_dict(sim)})

    def jobs() -> list[ShardJob]:
        seeds = scene_seeds("train", config.scenes)
        scene_of = [int(seeds[k * len(seeds) // config.demos]) for k in range(config.demos)]  # scene-major blocks
        return [ShardJob(str(data_dir / f"shard_{n:05d}.pt"),
                         list(range(lo, min(lo + ROLLOUTS_PER_SHARD, config.demos))),
                         scene_of[lo:lo + ROLLOUTS_PER_SHARD], str(collector_path), digest, spec, to_dict(sim))
                for n, lo in enumerate(range(0, config.demos, ROLLOUTS_PER_SHARD))]

    def collect(todo: list[ShardJob], written: Callable[[int], None]) -> None:
        def cleanup() -> None:
            close_worker_simulator()
            _WORKER.clear()

        run_shard_jobs(todo, _collect_shard, config.workers, ignore_sigint, written, cleanup)

    def entry(job: ShardJob) -> dict[str, Any]:
        demos = load_checkpoint(job.path)["demos"]
        return {"file": Path(job.path).name, "rollouts": len(job.ids),
                "frames": int(sum(d["actions"].shape[0] for d in demos))}

    return collect_round_shards(data_dir, spec.round_index, provenance, jobs, _shard_whole, collect, entry, progress)


def load_round(data_dir: Path) -> list[EncodedDemo]:
    """A collected round's rollouts, in rollout order."""
    demos = []
    for entry in read_index(data_dir)["shards"]:
        state = load_checkpoint(data_dir / entry["file"])
        demos.extend(EncodedDemo(**d) for d in state["demos"])
    return demos


def round_outcomes(data_dir: Path) -> dict[str, float]:
    """The round's closed-loop outcomes: goals reached per goal tried, and the per-rollout means."""
    table = torch.cat([load_checkpoint(data_dir / e["file"])["outcomes"] for e in read_index(data_dir)["shards"]])
    means = {k: float(table[:, i].mean()) for i, k in enumerate(OUTCOMES)}
    means["goal_success"] = float(table[:, 0].sum() / table[:, 1].sum().clamp(min=1))
    return means


def aggregate(sets: Sequence[Sequence[EncodedDemo]]) -> list[EncodedDemo]:
    """DAgger's ``D <- D u D_i``: the demonstrations, then every round's rollouts in order."""
    return [d for s in sets for d in s]


__all__ = ["KIND", "OUTCOMES", "Rollout", "RolloutSpec", "ShardJob", "agent_digest", "aggregate", "collect_round",
           "load_round", "mixing_rate", "rollout", "round_outcomes"]
