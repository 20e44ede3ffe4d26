"""Shortest-path demonstrations for Stage 2 (seed §3.1: behavioural cloning views the shortest path as
ground truth), stored as a shard store and split into D_T and D_V.

Collection walks PointNav episodes of the ``train`` split with the shortest-path expert. With
``action_noise`` the walker sometimes takes a random action while the label stays the expert's soft label
from the state actually reached (DART-style noise), so the data also shows how to recover. One shard
holds whole episodes; its arrays are per step:

``rgb`` uint8 HxWx3, ``depth`` float16 HxWx1 (in [0, 1]), ``pointgoal`` float32 [2], ``action`` int64
(taken), ``label`` float32 [3] (expert soft label), ``episode`` int64 (index in the episode list),
``step`` int64, ``scene`` int64 (scene seed).

Collection runs through :func:`autonav.data.collect.collect_shards` and follows its resume rule: shards are
written atomically and collection skips shards that already exist, so an interrupted collection resumes
where it stopped and yields the same data; a store made with other settings is refused.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autonav.data.collect import ShardJob, collect_shards, shard_file
from autonav.data.shards import FrameShards
from autonav.episodes import Episode, episode_from_dict, generate_episodes
from autonav.config import to_dict
from autonav.errors import EpisodeError
from autonav.policy.bc import Demonstration
from autonav.sim.agent import NUM_MOTION_ACTIONS
from autonav.sim.simulator import SimConfig
from autonav.sim.splits import parse_scene_id, split_of

EPISODES_PER_SHARD = 8


@dataclass(frozen=True)
class DemoSet:
    """Demonstrations in memory, with the scene of each (for by-scene splitting)."""

    demos: list[Demonstration]
    scenes: np.ndarray  # [E] int64 scene seed per demonstration

    def subset(self, indices: Sequence[int]) -> DemoSet:
        return DemoSet([self.demos[i] for i in indices], self.scenes[np.asarray(indices, dtype=np.int64)])

    def __len__(self) -> int:
        return len(self.demos)

    def __iter__(self) -> Iterator[Demonstration]:
        return iter(self.demos)


def _demonstrate_shard(job: ShardJob) -> dict[str, np.ndarray]:
    """Worker: walk the episodes of one shard with the expert; returns the shard's arrays.

    ``job.work`` is ``(episode records, index of the first, SimConfig fields, action_noise, max_steps, seed)``.
    """
    records, first_index, sim_fields, noise, max_steps, seed = job.work
    split = split_of(parse_scene_id(records[0]["scene_id"])) if records else "train"
    from autonav.envs import PointNavEnv
    from autonav.envs.config import PointNavConfig
    from autonav.sim.expert import ShortestPathExpert

    episodes = [episode_from_dict(r) for r in records]
    env = PointNavEnv(PointNavConfig(sim=SimConfig(**sim_fields), max_steps=max_steps), split=split, episodes=episodes)
    columns: dict[str, list[np.ndarray]] = {k: [] for k in ("rgb", "depth", "pointgoal", "action", "label", "episode", "step", "scene")}
    try:
        for k, episode in enumerate(episodes):
            index = first_index + k
            rng = np.random.default_rng([seed, index])
            obs, _ = env.reset(options={"episode_index": k})
            assert env.sim is not None
            # PointNav without STOP: the expert's soft labels are over the 3 motion actions.
            expert = ShortestPathExpert(env.sim, episode.goal_xy, env.config.success_distance, with_stop=False)
            scene_seed = parse_scene_id(episode.scene_id)
            t, done = 0, False
            while not done:
                label = np.asarray(expert.action_probs(env.sim.state), dtype=np.float32)
                action = int(np.argmax(label))
                if noise > 0 and rng.random() < noise:
                    action = int(rng.integers(NUM_MOTION_ACTIONS))
                columns["rgb"].append(obs["rgb"])
                columns["depth"].append(obs["depth"].astype(np.float16))
                columns["pointgoal"].append(obs["pointgoal_with_gps_compass"].astype(np.float32))
                columns["action"].append(np.int64(action))
                columns["label"].append(label)
                columns["episode"].append(np.int64(index))
                columns["step"].append(np.int64(t))
                columns["scene"].append(np.int64(scene_seed))
                obs, _, terminated, truncated, _ = env.step(action)
                done = terminated or truncated
                t += 1
    finally:
        env.close()
    return {k: np.stack(v) for k, v in columns.items()}


def collect_demonstrations(
    out_dir: str | Path,
    *,
    num_episodes: int,
    num_scenes: int,
    sim: SimConfig,
    seed: int,
    bands: Sequence[str] = ("easy", "medium", "hard"),
    action_noise: float = 0.1,
    max_steps: int = 500,
    workers: int = 2,
    progress: bool = True,
    resume: bool = True,
    split: str = "train",
) -> Path:
    """Demonstrate ``num_episodes`` episodes of ``split`` into the shard store ``out_dir`` (seeded); returns it.

    ``split`` is ``train`` for everything that learns from the demonstrations; a ``val`` store is held out
    (the ranking study's BC NLL on scenes no encoder or policy was trained on).

    The rule of :mod:`autonav.data.collect`: a complete store made with the same settings is reused, a
    partial one is resumed shard by shard (``resume=False`` refuses it instead), and a store made with
    other settings is a ConfigError naming the first differing setting.
    """
    provenance = {"kind": "demonstrations", "seed": seed, "num_episodes": num_episodes, "num_scenes": num_scenes,
                  "split": split, "action_noise": action_noise, "bands": list(bands), "max_steps": max_steps,
                  "sim": to_dict(sim)}

    def plan() -> list[ShardJob]:  # sampling the episodes costs scene builds: only when collecting
        per_scene = max(1, -(-num_episodes // num_scenes))
        episodes: list[Episode] = generate_episodes(
            split, num_episodes, seed=seed, bands=list(bands), episodes_per_scene=per_scene, sim_config=sim
        )
        sim_fields = to_dict(sim)
        starts = range(0, len(episodes), EPISODES_PER_SHARD)
        return [ShardJob(shard, (shard_file(shard),),
                         ([ep.to_dict() for ep in episodes[first:first + EPISODES_PER_SHARD]], first, sim_fields,
                          action_noise, max_steps, seed))
                for shard, first in enumerate(starts)]

    collect_shards(out_dir, plan, provenance, _demonstrate_shard, image_size=[sim.height, sim.width], workers=workers,
                   resume=resume, progress=progress, desc="demonstrations")
    return Path(out_dir)


def load_demonstrations(path: str | Path) -> DemoSet:
    """Read a demonstration store into memory as :class:`~autonav.policy.bc.Demonstration` objects.

    The observation of a step is the encoder input, HxWx4 float16: RGB / 255 and the normalised depth
    (the convention of :func:`autonav.policy.agent.observations_to_image`).
    """
    store = FrameShards(path)
    demos: list[Demonstration] = []
    scenes: list[int] = []
    for i in range(store.num_shards):
        data = store.load_shard(i)
        episode = data["episode"]
        cuts = np.flatnonzero(np.diff(episode) != 0) + 1
        for lo, hi in zip([0, *cuts.tolist()], [*cuts.tolist(), len(episode)]):
            if data["step"][lo] != 0:
                raise EpisodeError(f"{path}: shard {i} holds a partial episode {int(episode[lo])}")
            rgb = data["rgb"][lo:hi].astype(np.float16) / np.float16(255.0)
            obs = np.concatenate([rgb, data["depth"][lo:hi].astype(np.float16)], axis=-1)
            demos.append(Demonstration(observation=obs, goal=data["pointgoal"][lo:hi],
                                       action=data["action"][lo:hi], label=data["label"][lo:hi]))
            scenes.append(int(data["scene"][lo]))
    if len(demos) < 2:
        raise EpisodeError(f"{path}: need at least 2 demonstrations, found {len(demos)}")
    return DemoSet(demos, np.asarray(scenes, dtype=np.int64))


def split_demonstrations(
    demos: DemoSet, val_fraction: float, by_scene: bool, seed: int
) -> tuple[DemoSet, DemoSet]:
    """Split into (D_T, D_V), disjoint by episode, and by scene if ``by_scene`` (Algorithm 1)."""
    rng = np.random.default_rng([seed, 7])
    if by_scene:
        unique = np.unique(demos.scenes)
        if len(unique) < 2:
            raise EpisodeError("demos.split_by_scene: needs demonstrations from at least 2 scenes")
        n_val = min(len(unique) - 1, max(1, round(val_fraction * len(unique))))
        val_scenes = set(rng.permutation(unique)[:n_val].tolist())
        val = [i for i, s in enumerate(demos.scenes) if int(s) in val_scenes]
    else:
        n_val = min(len(demos) - 1, max(1, round(val_fraction * len(demos))))
        val = sorted(rng.permutation(len(demos))[:n_val].tolist())
    val_set = set(val)
    train = [i for i in range(len(demos)) if i not in val_set]
    return demos.subset(train), demos.subset(val)
