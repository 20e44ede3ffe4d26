"""Playing episodes with the DSAC agent in envs kept alive for the whole run: DAgger's rollouts and validation.

Why its own loop rather than :func:`autonav.evaluation.evaluate_batched`: that one builds its envs for every
call, and an env builds a simulator, a renderer and the target's geodesic field (about 0.35 s) for every scene
it visits; a run validates after every DAgger round and every few A2C updates, and collects a round between
them, on the same few scenes. :class:`EnvPool` keeps ``n`` ImageNav envs (each caching every training scene)
for the run, and :func:`play` runs a list of episodes on them, each slot taking a contiguous run of the list
(:class:`autonav.evaluation.SlotQueues`: the lists are grouped by target, so a slot stays in few scenes), with
one batched forward for all slots per step (:class:`~autonav.dsac.evaluate.DSACBatchPolicy`).

With ``beta > 0`` the expert's action is executed instead of the learner's with probability ``beta`` per step
(DAgger's mixture), and with ``labels`` every visited pose is recorded with the expert's action distribution
there. `autonav eval` keeps :func:`~autonav.dsac.evaluate.evaluate_dsac`, whose worker processes suit a bigger
machine.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autonav.dsac.evaluate import DSACBatchPolicy
from autonav.dsac.model import SiameseActorCritic
from autonav.envs import ImageNavConfig, ImageNavEnv
from autonav.episodes import Episode
from autonav.evaluation import SlotQueues
from autonav.metrics import EpisodeMetrics, metrics_from_info
from autonav.sim.expert import ShortestPathExpert


class EnvPool:
    """``n`` ImageNav envs of ``env_config`` that keep a simulator for each of ``scenes`` scenes."""

    def __init__(self, env_config: ImageNavConfig, n: int, scenes: int) -> None:
        config = dataclasses.replace(env_config, max_simulators=max(env_config.max_simulators, scenes))
        self.envs = [ImageNavEnv(config, split="train") for _ in range(max(1, n))]

    def __len__(self) -> int:
        return len(self.envs)

    def close(self) -> None:
        for env in self.envs:
            env.close()


@dataclass
class Played:
    """What :func:`play` returns: one record per episode, and with ``labels`` each episode's visited poses."""

    records: list[EpisodeMetrics]
    rows: list[list[tuple[Any, ...]]] = field(default_factory=list)
    """Per episode, per step: ``(rgb, depth, expert label, step, (x, y, yaw), executed action)``."""
    expert_share: list[float] = field(default_factory=list)
    env_steps: int = 0


def play(model: SiameseActorCritic, episodes: Sequence[Episode], pool: EnvPool, *, temperature: float, seed: int,
         beta: float = 0.0, labels: bool = False, max_steps: int | None = None,
         rng_seed: Sequence[int] = ()) -> Played:
    """Play every episode once (module docstring); ``max_steps`` stops an episode early (its record is then the
    env's running metrics), ``rng_seed`` seeds episode ``k``'s mixture draws with ``(*rng_seed, k)``."""
    model.eval()
    n = min(len(pool), len(episodes)) or 1
    policy = DSACBatchPolicy(model, temperature, seed)
    policy.begin(n)
    queues = SlotQueues(len(episodes), n)
    playing: list[int | None] = [None] * n
    obs: list[dict[str, Any] | None] = [None] * n
    experts: list[ShortestPathExpert | None] = [None] * n
    rngs: list[np.random.Generator | None] = [None] * n
    records: list[EpisodeMetrics | None] = [None] * len(episodes)
    rows: list[list[tuple[Any, ...]]] = [[] for _ in episodes]
    moves, expert_moves = [0] * len(episodes), [0] * len(episodes)
    env_steps = 0

    def start(slot: int) -> None:
        k = queues.next(slot)
        playing[slot] = k
        if k is None:
            return
        env, episode = pool.envs[slot], episodes[k]
        obs[slot], _ = env.reset(options={"episode": episode})
        assert env.sim is not None
        if beta > 0 or labels:
            experts[slot] = ShortestPathExpert(env.sim, episode.goal_xy, goal_radius=env.config.success_distance,
                                               with_stop=False)
            rngs[slot] = np.random.default_rng([*rng_seed, k])
        policy.start_episode(slot, episode)

    for slot in range(n):
        start(slot)
    while any(k is not None for k in playing):
        live = [s for s in range(n) if playing[s] is not None]
        stacked = {key: np.stack([obs[s if playing[s] is not None else live[0]][key] for s in range(n)])
                   for key in obs[live[0]]}
        learner = policy.act(stacked)
        for slot in live:
            k, env = playing[slot], pool.envs[slot]
            assert k is not None and env.sim is not None
            action = int(learner[slot])
            expert = experts[slot]
            if expert is not None:
                state = env.sim.state
                by_expert = beta > 0 and rngs[slot].random() < beta
                if by_expert:
                    action = expert.action(state)
                if labels:
                    rows[k].append((obs[slot]["rgb"], obs[slot]["depth"], expert.action_probs(state), moves[k],
                                    (state.x, state.y, state.yaw), action))
                expert_moves[k] += int(by_expert)
            obs[slot], _, terminated, truncated, info = env.step(action)
            moves[k] += 1
            env_steps += 1
            if terminated or truncated or (max_steps is not None and moves[k] >= max_steps):
                records[k] = metrics_from_info(info)
                start(slot)
    done = [r for r in records if r is not None]
    assert len(done) == len(episodes)
    return Played(done, rows, [e / max(m, 1) for e, m in zip(expert_moves, moves)], env_steps)


__all__ = ["EnvPool", "Played", "play"]
