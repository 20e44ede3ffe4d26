"""DAgger (Ross et al. 2011; seed ``imitating-shortest-paths-dsac``) as the retrain stage between BC and PPO.

Behavioural cloning only ever sees the expert's states, so the first mistake of the learner takes it where
it has no data (the agent pinned against a wall beside a doorway). DAgger closes that gap. Round ``i``:

1. roll out the mixture ``pi_i = beta_i * expert + (1 - beta_i) * learner`` (per step: with probability
   ``beta_i`` the expert's action is executed, otherwise the learner's own: sampled at the retrain's
   ``temperature``, the way it will act when evaluated, or its argmax at temperature 0), with
   ``beta_i = beta * beta_decay ** (i - 1)``;
2. label *every* visited state with the expert's soft label (:class:`~autonav.sim.expert.ShortestPathExpert`
   works from any free pose, so it needs no stored plan);
3. aggregate: the BC demonstrations plus every round so far;
4. retrain the policy (warm-started) on the aggregate with the BC trainer.

**Data.** Collection runs in worker processes (one torch thread each), one shard of episodes per job. A
worker loads the round's collecting agent from ``round_XX/collector.pt`` and stores what the policy read -
the frozen encoder's output, computed once while acting - so training never runs the CNN. With
``envs > 0`` the envs step in a shared-memory vector env instead and the learner makes one batched
forward per step here (:func:`_collect_batched`); each episode keeps its own RNG streams, so both
layouts collect the same data. Rollouts stop at ``dagger.max_steps``: a failing learner's hundreds of
steps against one wall would otherwise outweigh everything else in the aggregate. A shard is
written atomically; an interrupted round resumes shard by shard. The round's index records the digest of
the collecting agent, so data made by another policy (a changed BC stage, another seed) is refused
instead of silently mixed in.

Layout under ``dagger/``::

    round_01/collector.pt      the agent that collected round 1 (= the BC agent)
    round_01/data/             shards + index.json (provenance, per-episode outcomes)
    round_01/train/            the BC trainer's checkpoint on the aggregate (resumes exactly)
    round_01/policy.pt         the policy after round 1's training (the round is complete)
    ...
    agent.pt                   the agent after the last round
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.config import to_dict
from autonav.data.shards import read_index
from autonav.utils.files import atomic_write_bytes
from autonav.utils.workers import ignore_sigint
from autonav.utils.distributed import on_main
from autonav.episodes import Episode, episode_from_dict, generate_episodes
from autonav.errors import CheckpointError, ConfigError
from autonav.policy import Demonstration
from autonav.policy.demos import DemoSet
from autonav.retrain import rounds
from autonav.retrain.agent import TrainedAgent, load_agent, save_agent
from autonav.retrain.rounds import collect_round_shards, existing_round, mixing_rate, run_shard_jobs, weights_digest
from autonav.sim.splits import parse_scene_id

EPISODES_PER_SHARD = 8
OUTCOMES: tuple[str, ...] = ("success", "spl", "steps", "collisions", "expert_share")
"""Per-episode columns of a shard's ``outcomes`` table: how the mixture did in closed loop."""
_ROUND_SEED_SALT = 7919  # keeps DAgger's episodes apart from the demonstrations' (same run seed)


def agent_digest(agent: TrainedAgent) -> str:
    """Digest of the weights an agent acts with (encoder and policy): names the policy that collected a round."""
    return weights_digest(agent.encoder, agent.policy, extra=f"{agent.blind}/{agent.feature_source}")


# ------------------------------------------------------------------------------------------------ workers
_WORKER: dict[str, Any] = {}


def _worker_agent(path: str, digest: str) -> TrainedAgent:
    """The collecting agent, loaded once per process and round (keyed by the file's digest)."""
    if _WORKER.get("digest") != digest:
        agent = load_agent(path)
        agent.encoder.eval()
        agent.policy.eval()
        _WORKER.update(digest=digest, agent=agent)
    return _WORKER["agent"]


@dataclass(frozen=True)
class ShardJob:
    """One worker job: walk ``episodes`` with the mixture policy and write them to ``path``."""

    path: str
    episodes: list[dict[str, Any]]
    first_index: int
    agent_path: str
    agent_digest: str
    task: dict[str, Any]
    beta: float
    seed: int
    threads: int = 1
    temperature: float = 0.0
    """The learner's action rule: 0 its argmax, otherwise sampled at this temperature."""


def _collect_shard(job: ShardJob) -> None:
    """Worker: the shard's episodes one after the other in one env with a batch-1 forward (the
    :func:`_collect_batched` loop with one env in this process); writes the shard."""
    torch.set_num_threads(job.threads)
    _collect_batched([job], _worker_agent(job.agent_path, job.agent_digest), envs=1, workers=0)


class ExpertLabeller:
    """The expert's soft label and the true pose of an env's current state, computed in the env's worker
    (where the simulator lives) and handed back in ``info`` (an :class:`EpisodeQueueEnv` labeller)."""

    def __init__(self) -> None:
        self._episode_id: str | None = None
        self._expert: Any = None

    def __call__(self, env: Any) -> dict[str, Any]:
        from autonav.sim.expert import ShortestPathExpert

        episode = env.current_episode
        if episode.episode_id != self._episode_id:
            self._expert = ShortestPathExpert(env.sim, episode.goal_xy, env.config.success_distance, with_stop=False)
            self._episode_id = episode.episode_id
        state = env.sim.state
        return {"expert_label": np.asarray(self._expert.action_probs(state), dtype=np.float32),
                "pose": np.array([state.x, state.y, state.yaw], dtype=np.float64)}


def _labelled_env(task: dict[str, Any]) -> Any:
    from autonav.config import from_dict
    from autonav.envs import PointNavEnv
    from autonav.envs.config import PointNavConfig
    from autonav.envs.episode_queue import EpisodeQueueEnv

    return EpisodeQueueEnv(PointNavEnv(from_dict(PointNavConfig, task), split="train"), labeller=ExpertLabeller())


class _EpisodeRows:
    """One episode's collected columns (the shard layout) and its mixture RNG streams: a function of the
    round's seed and the episode's index alone, so every layout collects the same data."""

    def __init__(self, job: ShardJob, k: int) -> None:
        self.record = job.episodes[k]
        self.index = job.first_index + k
        self.scene = parse_scene_id(self.record["scene_id"])
        self.rng = np.random.default_rng([job.seed, self.index])
        self.sampler = torch.Generator().manual_seed(int(self.rng.integers(2**62)))
        self.columns: dict[str, list[np.ndarray]] = {k: [] for k in ("feature", "pointgoal", "action", "label",
                                                                     "learner", "pose", "episode", "step", "scene")}
        self.expert_steps = 0
        self.outcome: dict[str, float] | None = None


def _collect_batched(jobs: Sequence[ShardJob], agent: TrainedAgent, envs: int, workers: int, groups: int = 1,
                     shard_written: Callable[[int], None] | None = None) -> None:
    """Collect ``jobs`` through a vector env: ``envs`` envs in ``workers`` processes (0: this one), in
    ``groups`` pipelined env groups, the learner's batched forward here. Each episode keeps its own RNG
    streams (:class:`_EpisodeRows`), so the data are the same up to the float rounding of a batch; a shard
    is written when its last episode ends."""
    from functools import partial

    from autonav.evaluation import EpisodeSlots, drive_slots, make_env_groups
    from autonav.retrain.agent import BatchedAgentPolicy

    beta = jobs[0].beta
    episodes = [_EpisodeRows(job, k) for job in jobs for k in range(len(job.episodes))]
    shard_of = [n for n, job in enumerate(jobs) for _ in job.episodes]
    left = [len(job.episodes) for job in jobs]
    num_envs = max(1, min(envs, len(episodes)))
    policy = BatchedAgentPolicy(agent, temperature=jobs[0].temperature)
    infos: list[dict[str, Any]] = [{} for _ in range(num_envs)]  # each slot's last step (or reset) info
    written = 0

    def start(slot: int, index: int) -> None:
        policy.start_episode(slot, episode_from_dict(episodes[index].record), episodes[index].sampler)

    def on_reset() -> None:
        for group, sl in zip(vec.groups, vec.slices):
            infos[sl] = list(group.reset_infos)
        slots.start(start)

    def act(obs: dict[str, np.ndarray], sl: slice) -> np.ndarray:
        """The learner's actions for one group, mixed with the expert's at rate beta; records every step."""
        learner = policy.act(obs, sl)
        features = policy.last_features
        assert features is not None
        executed = learner.copy()
        for local, index in enumerate(slots.playing[sl]):
            if index is None:
                continue
            slot = sl.start + local
            rows, label = episodes[index], infos[slot]["expert_label"]
            if beta > 0 and rows.rng.random() < beta:
                executed[local] = int(np.argmax(label))  # the expert's action (ties: forward, left, right)
                rows.expert_steps += 1
            cols, t = rows.columns, len(rows.columns["action"])
            cols["feature"].append(features[local].float().numpy())
            cols["pointgoal"].append(np.asarray(obs["pointgoal_with_gps_compass"][local], dtype=np.float32))
            cols["action"].append(np.int64(executed[local]))
            cols["label"].append(label)
            cols["learner"].append(np.int64(learner[local]))
            cols["pose"].append(infos[slot]["pose"])
            cols["episode"].append(np.int64(rows.index))
            cols["step"].append(np.int64(t))
            cols["scene"].append(np.int64(rows.scene))
        policy.prev[sl] = torch.as_tensor(executed, dtype=torch.long)  # the GRU's previous action: the executed one
        return executed

    def stepped(sl: slice, dones: np.ndarray, step_infos: list[dict]) -> None:
        nonlocal written
        infos[sl] = step_infos
        group = vec.groups[vec.slices.index(sl)]
        for local in map(int, np.flatnonzero(dones)):
            index = slots.finish(sl.start + local, start)
            rows, end = episodes[index], step_infos[local]
            steps = len(rows.columns["action"])
            rows.outcome = {"success": float(end.get("success", 0.0)), "spl": float(end.get("spl", 0.0)),
                            "steps": float(steps), "collisions": float(end.get("collisions", 0.0)),
                            "expert_share": rows.expert_steps / max(steps, 1)}
            infos[sl.start + local] = group.reset_infos[local]
            shard = shard_of[index]
            left[shard] -= 1
            if left[shard] == 0:
                _write_rows(Path(jobs[shard].path), [e for e, n in zip(episodes, shard_of) if n == shard])
                written += 1
                if shard_written is not None:
                    shard_written(written)

    vec = make_env_groups(partial(_labelled_env, jobs[0].task), num_envs, workers, groups)
    try:
        slots = EpisodeSlots(vec, num_envs, len(episodes), lambda index: episode_from_dict(episodes[index].record))
        policy.begin(num_envs)
        drive_slots(vec, slots, act, stepped, on_reset=on_reset)
    finally:
        vec.close()


def _write_rows(path: Path, episodes: Sequence[_EpisodeRows]) -> None:
    """A shard from its finished episodes, in their order: the arrays :func:`_collect_shard` writes."""
    keys = episodes[0].columns.keys()
    arrays = {k: np.stack([v for e in episodes for v in e.columns[k]]) for k in keys}
    arrays["outcomes"] = np.asarray([[e.outcome[k] for k in OUTCOMES] for e in episodes  # type: ignore[index]
                                     ], dtype=np.float64)
    _write_npz(path, arrays)
    for e in episodes:
        e.columns = {k: [] for k in keys}  # written: free the rows


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """One shard, atomically: per-step arrays plus the per-episode ``outcomes`` table (:data:`OUTCOMES`)."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def _worker_init() -> None:
    """Pool initializer: one torch thread, no spinning, and Ctrl-C left to the parent to report."""
    from autonav.utils.threads import configure_worker

    configure_worker()
    ignore_sigint()


# ------------------------------------------------------------------------------------------------ a round
@dataclass(frozen=True)
class RoundSpec:
    """What one round collects: which episodes, with which policy and mixing rate."""

    round_index: int
    num_episodes: int
    episodes_per_scene: int
    bands: tuple[str, ...]
    beta: float
    seed: int
    workers: int
    temperature: float = 0.0
    """The learner's action rule while collecting (0: argmax)."""
    envs: int = 0
    """Envs stepped side by side by the workers, one batched forward per step here (0: whole shards per
    worker, each with one env and a batch-1 forward)."""
    groups: int = 1
    """With ``envs > 0``: env groups stepped as a pipeline (:func:`autonav.evaluation.drive_slots`)."""


def round_episodes(spec: RoundSpec, sim: Any) -> list[Episode]:
    """The round's ``train`` episodes: deterministic in ``(seed, round)``, disjoint from the demonstrations' draw."""
    seed = spec.seed * _ROUND_SEED_SALT + spec.round_index
    return generate_episodes("train", spec.num_episodes, seed=seed, bands=list(spec.bands),
                             episodes_per_scene=spec.episodes_per_scene, sim_config=sim)


def collect_round(
    data_dir: Path, spec: RoundSpec, collector_path: Path, digest: str, task: dict[str, Any], sim: Any,
    progress: bool | Callable[[int, int], None] | None = None,
) -> Path:
    """Collect (or finish collecting) one round into ``data_dir``; refuse data another policy collected.

    ``digest`` names the collecting agent's weights (:func:`agent_digest`); ``collector_path`` holds them.
    Under torchrun the shards still to collect are dealt out over the ranks (rank r takes every W-th, each
    with its own envs and workers) and rank 0 writes the index once all are there.
    """
    provenance = {"kind": "dagger", "round": spec.round_index, "collector_digest": digest, "beta": spec.beta,
                  "temperature": spec.temperature,
                  "seed": spec.seed, "num_episodes": spec.num_episodes,
                  "episodes_per_scene": spec.episodes_per_scene, "bands": list(spec.bands), "task": task}

    def jobs() -> list[ShardJob]:
        episodes = round_episodes(spec, sim)
        return [ShardJob(str(data_dir / f"shard_{n:05d}.npz"),
                         [ep.to_dict() for ep in episodes[lo:lo + EPISODES_PER_SHARD]], lo, str(collector_path),
                         digest, task, spec.beta, spec.seed * 1000 + spec.round_index, temperature=spec.temperature)
                for n, lo in enumerate(range(0, len(episodes), EPISODES_PER_SHARD))]

    def collect(todo: list[ShardJob], written: Callable[[int], None]) -> None:
        if spec.envs > 0:
            _collect_batched(todo, load_agent(collector_path), spec.envs, spec.workers, spec.groups, written)
        else:
            run_shard_jobs(todo, _collect_shard, spec.workers, _worker_init, written)

    def entry(job: ShardJob) -> dict[str, Any]:
        with np.load(job.path) as data:
            return {"file": Path(job.path).name, "frames": int(data["action"].shape[0]),
                    "episodes": int(data["outcomes"].shape[0])}

    return collect_round_shards(data_dir, spec.round_index, provenance, jobs, _shard_readable, collect, entry, progress)


def _shard_readable(path: Path) -> bool:
    """Whether ``path`` is a whole shard: present, and a zip whose directory reads (a truncation cuts it off)."""
    try:
        with np.load(path) as data:
            return "action" in data.files and "outcomes" in data.files
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return False


def round_ready(data_dir: Path) -> bool:
    """Whether a round's data are complete and every shard is whole (a finished round re-collects them if not)."""
    try:
        index = read_index(data_dir)
    except ConfigError:
        return False
    return bool(index.get("complete")) and all(_shard_readable(data_dir / s["file"]) for s in index["shards"])


def recollect_round(data_dir: Path, spec: RoundSpec, collector_path: Path, task: dict[str, Any], sim: Any,
                    progress: bool | Callable[[int, int], None] | None = None) -> Path:
    """Collect a finished round's data again (deleted or torn since) with the round's own saved collector.

    Why this works: a round's data depend only on its collector and its spec, both kept, so the new shards
    equal the lost ones. Without ``collector.pt`` there is nothing to collect with: one line says what to delete.
    """
    if not collector_path.is_file():
        raise CheckpointError(f"{data_dir}: this DAgger round's data and its collector.pt are gone; delete "
                              f"{data_dir.parent} and run again with --resume, which redoes the round")
    digest = on_main(lambda: agent_digest(load_agent(collector_path)))
    return collect_round(data_dir, spec, collector_path, digest, task, sim, progress=progress)


def _open_shard(data_dir: Path, name: str) -> Any:
    """``np.load`` of one shard of a round; a missing or torn one is one line naming the folder to delete."""
    path = data_dir / name
    try:
        return np.load(path)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        raise CheckpointError(f"{path}: DAgger shard missing or torn; delete {data_dir.parent} and run again "
                              "with --resume, which redoes the round") from None


def load_round(data_dir: Path) -> DemoSet:
    """A collected round as demonstrations whose observations are the stored policy inputs."""
    index = read_index(data_dir)
    demos: list[Demonstration] = []
    scenes: list[int] = []
    for entry in index["shards"]:
        with _open_shard(data_dir, entry["file"]) as data:
            arrays = {k: data[k] for k in data.files if k != "outcomes"}
        cuts = np.flatnonzero(np.diff(arrays["episode"]) != 0) + 1
        for lo, hi in zip([0, *cuts.tolist()], [*cuts.tolist(), len(arrays["episode"])]):
            demos.append(Demonstration(observation=arrays["feature"][lo:hi], goal=arrays["pointgoal"][lo:hi],
                                       action=arrays["action"][lo:hi], label=arrays["label"][lo:hi]))
            scenes.append(int(arrays["scene"][lo]))
    return DemoSet(demos, np.asarray(scenes, dtype=np.int64))


def round_outcomes(data_dir: Path) -> dict[str, float]:
    """Means of the round's closed-loop outcomes (Success, SPL, steps, collisions, expert share per episode)."""
    tables = []
    for entry in read_index(data_dir)["shards"]:
        with _open_shard(data_dir, entry["file"]) as data:
            tables.append(data["outcomes"])
    table = np.concatenate(tables)
    return {key: float(table[:, k].mean()) for k, key in enumerate(OUTCOMES)}


def concat(sets: Sequence[DemoSet]) -> DemoSet:
    """The aggregate of several demonstration sets (DAgger's D <- D u D_i)."""
    demos = [d for s in sets for d in s.demos]
    return DemoSet(demos, np.concatenate([s.scenes for s in sets]))


def task_fields(task: Any) -> dict[str, Any]:
    """A task config as plain data (what a worker rebuilds its env from)."""
    return to_dict(task)


def save_collector(path: Path, agent: TrainedAgent) -> str:
    """Write the round's collecting agent and return its digest; a resumed round must find the same one."""
    return rounds.save_collector(path, agent_digest(agent), lambda p: agent_digest(load_agent(p)),
                                 lambda p: save_agent(p, agent))


__all__ = [
    "EPISODES_PER_SHARD",
    "RoundSpec",
    "collect_round",
    "concat",
    "agent_digest",
    "existing_round",
    "load_round",
    "mixing_rate",
    "recollect_round",
    "round_ready",
    "round_episodes",
    "round_outcomes",
    "save_collector",
    "task_fields",
]
