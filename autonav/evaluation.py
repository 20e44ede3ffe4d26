"""Run a policy over a list of episodes and score it: the one evaluation loop every command uses.

A policy is any callable ``policy(obs, state) -> action``. ``obs`` is the environment's observation
dict; ``state`` is an :class:`EvalState` with the episode, the step count, the previous action, a
per-episode ``memory`` dict the policy may use for its own state (e.g. a GRU hidden state, cleared at
every episode start) and, for oracles such as the shortest-path expert, the live simulator and the
agent's true pose. Keeping the hidden state in ``state.memory`` rather than in the policy object lets
one policy object serve many episodes and worker processes without bookkeeping.

With ``num_workers > 0`` the episodes are split into contiguous chunks (episode files are grouped by
scene, so each worker builds few scenes) and run in ``spawn`` worker processes; the policy and the
environment settings must then be picklable. Records come back in the order of the episode list.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from autonav.envs import ImageNavConfig, ImageNavEnv, NavEnv, NavTaskConfig, PointNavConfig, PointNavEnv
from autonav.episodes import Episode
from autonav.metrics import EpisodeMetrics, aggregate
from autonav.sim.agent import AgentState
from autonav.sim.simulator import Simulator
from autonav.utils.workers import ignore_sigint

Task = Literal["pointnav", "imagenav"]


@dataclass
class EvalState:
    """Everything a policy may look at besides the observation (see the module docstring)."""

    episode: Episode
    sim: Simulator
    """The live simulator; for oracles and experts, not for learned policies."""
    agent: AgentState
    """The agent's true pose after the last step."""
    num_actions: int
    step: int = 0
    prev_action: int | None = None
    memory: dict[str, Any] = field(default_factory=dict)
    """Per-episode scratch space owned by the policy; empty at every episode start."""


Policy = Callable[[dict[str, Any], EvalState], int]
"""``policy(obs, state) -> action``. A policy may also define ``episode_extras(state) -> dict[str, float]``,
called once when an episode ends; its entries become extra columns of that episode's record."""


@dataclass
class EvalResult:
    """Per-episode records, their aggregate (mean and 95% CI) and, on request, the trajectories."""

    records: list[EpisodeMetrics]
    summary: dict[str, dict[str, float]]
    trajectories: dict[str, list[tuple[float, float, float]]] | None = None


def make_env(task: Task = "pointnav", config: NavTaskConfig | None = None, split: str = "val", **kwargs: Any) -> NavEnv:
    """Build the environment of ``task`` (``"pointnav"`` or ``"imagenav"``)."""
    if task == "pointnav":
        return PointNavEnv(config if config is not None else PointNavConfig(), split, **kwargs)
    if task == "imagenav":
        return ImageNavEnv(config if config is not None else ImageNavConfig(), split, **kwargs)
    raise ValueError(f"task: expected 'pointnav' or 'imagenav', got {task!r}")


def run_episode(
    env: NavEnv,
    policy: Policy,
    episode: Episode,
    on_step: Callable[[NavEnv, dict[str, Any]], None] | None = None,
) -> EpisodeMetrics:
    """Play one episode to its end; ``on_step(env, obs)`` sees the start and every later observation."""
    obs, _ = env.reset(options={"episode": episode})
    assert env.sim is not None
    state = EvalState(episode=episode, sim=env.sim, agent=env.sim.state, num_actions=env.num_actions)
    if on_step is not None:
        on_step(env, obs)
    done = False
    while not done:
        action = int(policy(obs, state))
        obs, _, terminated, truncated, _ = env.step(action)
        state.step += 1
        state.prev_action = action
        state.agent = env.sim.state
        done = terminated or truncated
        if on_step is not None:
            on_step(env, obs)
    metrics = env.metrics
    report = getattr(policy, "episode_extras", None)
    if callable(report):  # a policy's own per-episode figures, e.g. the memory agent's node count
        metrics = dataclasses.replace(metrics, extra={k: float(v) for k, v in report(state).items()})
    return metrics


def evaluate(
    policy: Policy,
    episodes: Sequence[Episode],
    task: Task = "pointnav",
    config: NavTaskConfig | None = None,
    split: str = "val",
    num_workers: int = 0,
    record_trajectories: bool = False,
    progress: Callable[[int], None] | None = None,
) -> EvalResult:
    """Score ``policy`` on ``episodes``; ``progress(k)`` is called as episodes finish (k at a time)."""
    episodes = list(episodes)
    if num_workers <= 0 or len(episodes) <= 1:
        records, trajectories = _run_chunk(policy, episodes, task, config, split, record_trajectories, progress)
    else:
        chunks = [list(c) for c in np.array_split(np.arange(len(episodes)), min(num_workers, len(episodes)))]
        records, trajectories = [], {}
        with ProcessPoolExecutor(max_workers=len(chunks), mp_context=mp.get_context("spawn"),
                                 initializer=ignore_sigint) as pool:
            futures = [
                pool.submit(_run_chunk, policy, [episodes[i] for i in c], task, config, split, record_trajectories, None)
                for c in chunks
            ]
            for future, chunk in zip(futures, chunks):
                recs, trajs = future.result()
                records.extend(recs)
                trajectories.update(trajs)
                if progress is not None:
                    progress(len(chunk))
    return EvalResult(records, aggregate(records), trajectories if record_trajectories else None)


def _run_chunk(
    policy: Policy,
    episodes: list[Episode],
    task: Task,
    config: NavTaskConfig | None,
    split: str,
    record_trajectories: bool,
    progress: Callable[[int], None] | None,
) -> tuple[list[EpisodeMetrics], dict[str, list[tuple[float, float, float]]]]:
    env = make_env(task, config, split)
    records: list[EpisodeMetrics] = []
    trajectories: dict[str, list[tuple[float, float, float]]] = {}
    try:
        for episode in episodes:
            records.append(run_episode(env, policy, episode))
            if record_trajectories:
                trajectories[episode.episode_id] = list(env.trajectory)
            if progress is not None:
                progress(1)
    finally:
        env.close()
    return records, trajectories


class ExpertPolicy:
    """The shortest-path expert as a policy: an oracle baseline and the demo's driver.

    It reads the simulator and the true pose from ``state`` (never the observation); one expert per
    episode is kept in ``state.memory``. STOP is used exactly when the task has it (``Discrete(4)``); give
    ``goal_radius`` at or slightly below the task's success distance so its STOP lands inside the radius.
    """

    def __init__(self, goal_radius: float) -> None:
        self.goal_radius = goal_radius

    def __call__(self, obs: dict[str, Any], state: EvalState) -> int:
        from autonav.sim.expert import ShortestPathExpert

        expert = state.memory.get("expert")
        if expert is None:
            with_stop = state.num_actions == 4
            expert = ShortestPathExpert(state.sim, state.episode.goal_xy, self.goal_radius, with_stop=with_stop)
            state.memory["expert"] = expert
        return int(expert.action(state.agent))
