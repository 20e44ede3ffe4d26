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

:func:`evaluate_batched` is the fast path for learned policies: the envs step in a vector env
(``SharedMemoryVecEnv``: worker processes that only render and step, observations in shared memory) and
the policy makes one batched forward for all of them per step (a :class:`BatchPolicy`). Episodes go to
the envs as they free up (:class:`~autonav.envs.episode_queue.EpisodeQueueEnv`), so one long episode does
not hold up a whole chunk.

:class:`EvalRun` and :class:`Evaluation` are the contract between `autonav eval` and an agent kind
(:mod:`autonav.agents`): the settings every kind shares, and what a kind's evaluator returns. They live here,
below the kinds' packages, so that a kind's evaluator implements them without importing the registry.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import zlib
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from autonav.envs import ImageNavConfig, ImageNavEnv, NavEnv, NavTaskConfig, PointNavConfig, PointNavEnv
from autonav.episodes import Episode
from autonav.metrics import EpisodeMetrics, aggregate, metrics_from_info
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


@dataclass(frozen=True)
class EvalRun:
    """The `autonav eval` settings every agent kind shares."""

    checkpoint: str
    split: str = "test"
    deterministic: bool | None = None
    """``--deterministic`` (True), ``--sampled`` (False) or neither (None: the kind's default rule)."""
    seed: int = 0
    workers: int = 2
    maps: int = 4


class Evaluation(Protocol):
    """One agent set up for `autonav eval` (options checked); the command supplies episodes and writes the report."""

    label: str
    """Legend of the SPL-vs-distance plot."""
    mode: str
    """``deterministic`` or ``sampled``."""

    def run(self, episodes: Sequence[Any], progress: Callable[[int], None] | None) -> EvalResult:
        """Score the agent on ``episodes``."""

    def pictures(self, episodes: Sequence[Any], result: EvalResult, out: Path) -> dict[str, list[str]]:
        """Draw the kind's pictures next to ``out`` (results.json); ``{"maps": [...]}`` or ``{"graphs": [...]}``."""

    def fields(self, result: EvalResult) -> dict[str, Any]:
        """The kind's own results.json fields (architecture, stage, mode, ...)."""

    def console(self, result: EvalResult, num_episodes: int, seconds: float, load: Any) -> tuple[str, list[str]]:
        """The console's first line and the lines after the table."""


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


class BatchPolicy(Protocol):
    """A policy acting for ``N`` env slots at once (:func:`evaluate_batched`, DAgger collection).

    ``begin(N)`` is called once, ``start_episode(slot, episode)`` whenever a slot starts an episode (its
    recurrent state and action sampler restart there), and ``act(obs, slots)`` gets the stacked
    observations of the contiguous slots ``slots`` (all ``N`` when None; idle ones included, whose actions
    are ignored) and returns one action per slot. A pipelined evaluation acts on one env group's slots
    at a time.
    """

    def begin(self, num_envs: int) -> None: ...

    def start_episode(self, slot: int, episode: Episode) -> None: ...

    def act(self, obs: dict[str, np.ndarray], slots: slice | None = None) -> np.ndarray: ...


class VecEnvGroups:
    """Several vector envs seen as one for per-env calls: env ``i`` is the ``i``-th of their concatenation.

    :class:`EpisodeSlots` hands episodes out through it; stepping stays per group (pipelined loops).
    """

    def __init__(self, groups: Sequence[Any]) -> None:
        self.groups = list(groups)
        bounds = np.cumsum([0] + [g.num_envs for g in self.groups])
        self.slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self.num_envs = int(bounds[-1])

    def env_method(self, name: str, *args: Any, indices: Sequence[int]) -> list[Any]:
        out = []
        for i in indices:
            g = next(k for k, sl in enumerate(self.slices) if sl.start <= i < sl.stop)
            out += self.groups[g].env_method(name, *args, indices=[i - self.slices[g].start])
        return out

    def close(self) -> None:
        for group in self.groups:
            group.close()


def make_env_groups(factory: Callable[[], Any], num_envs: int, num_workers: int, groups: int) -> VecEnvGroups:
    """``num_envs`` queue envs in ``groups`` vector envs, the ``num_workers`` processes shared out between
    them (``num_workers == 0``: SB3's ``DummyVecEnv`` in this process)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from autonav.envs.vector import SharedMemoryVecEnv, split_envs

    groups = max(1, min(groups, num_envs, num_workers if num_workers > 0 else num_envs))
    made: list[Any] = []
    try:
        for envs, workers in zip(split_envs(num_envs, groups), split_envs(max(num_workers, groups), groups)):
            made.append(SharedMemoryVecEnv([factory] * len(envs), len(workers)) if num_workers > 0
                        else DummyVecEnv([factory] * len(envs)))
    except BaseException:
        for vec in made:
            vec.close()
        raise
    return VecEnvGroups(made)


def drive_slots(vec: VecEnvGroups, slots: EpisodeSlots, act: Callable[[dict[str, np.ndarray], slice], np.ndarray],
                stepped: Callable[[slice, np.ndarray, list[dict]], None],
                on_reset: Callable[[], None] | None = None) -> None:
    """Reset, then step every group of ``vec`` until no slot of ``slots`` plays an episode, as a pipeline.

    ``on_reset()`` runs after the reset, before anything acts. ``act(obs, sl)`` returns the actions of
    the slots ``sl`` (one group) for their observations; ``stepped(sl, dones, infos)`` is told each
    group's step results before the group acts again. Every group's step is in flight while another
    group acts, so with groups in separate worker processes the learner's forward overlaps their
    rendering; with one group this is the plain act / step loop.
    """
    observations = [group.reset() for group in vec.groups]
    if on_reset is not None:
        on_reset()
    for group, sl, obs in zip(vec.groups, vec.slices, observations):
        group.step_async(np.asarray(act(obs, sl)))
    while slots.active:
        for group, sl in zip(vec.groups, vec.slices):
            obs, _, dones, infos = group.step_wait()
            stepped(sl, dones, list(infos))
            if slots.active:
                group.step_async(np.asarray(act(obs, sl)))


def _queue_env(task: Task, config: NavTaskConfig | None, split: str) -> Any:
    from autonav.envs.episode_queue import EpisodeQueueEnv

    return EpisodeQueueEnv(make_env(task, config, split))


def evaluate_batched(
    policy: BatchPolicy,
    episodes: Sequence[Episode],
    task: Task = "pointnav",
    config: NavTaskConfig | None = None,
    split: str = "val",
    num_envs: int = 8,
    num_workers: int = 2,
    record_trajectories: bool = False,
    progress: Callable[[int], None] | None = None,
    groups: int = 1,
) -> EvalResult:
    """Score a :class:`BatchPolicy` on ``episodes`` with ``num_envs`` envs in ``num_workers`` processes.

    ``num_workers=0`` steps the envs in this process (SB3's ``DummyVecEnv``). ``groups > 1`` splits envs
    and workers into that many vector envs stepped as a pipeline: the policy's forward for one group runs
    while the others render (as :class:`autonav.rl.RolloutCollector` does). Records come back in the
    order of ``episodes``. For a given ``num_envs`` the result is reproducible; across ``num_envs`` or
    ``groups`` the batched forward rounds differently in the last float bits, which can (rarely) flip a
    sampled action.
    """
    from functools import partial

    episodes = list(episodes)
    if num_envs < 1 or num_workers < 0:
        raise ValueError(f"num_envs must be >= 1 and num_workers >= 0, got {num_envs} and {num_workers}")
    num_envs = max(1, min(num_envs, len(episodes)))
    records: list[EpisodeMetrics | None] = [None] * len(episodes)
    trajectories: dict[str, list[tuple[float, float, float]]] = {}
    if not episodes:
        return EvalResult([], aggregate([]), {} if record_trajectories else None)
    factory = partial(_queue_env, task, config, split)

    def start(slot: int, index: int) -> None:
        policy.start_episode(slot, episodes[index])

    def stepped(sl: slice, dones: np.ndarray, infos: list[dict]) -> None:
        for local in map(int, np.flatnonzero(dones)):
            index = slots.finish(sl.start + local, start)
            records[index] = metrics_from_info(infos[local])
            if record_trajectories:
                trajectories[episodes[index].episode_id] = [tuple(p) for p in infos[local]["trajectory"]]
            if progress is not None:
                progress(1)

    vec = make_env_groups(factory, num_envs, num_workers, groups)
    try:
        slots = EpisodeSlots(vec, num_envs, len(episodes), lambda index: episodes[index])
        policy.begin(num_envs)
        # The slots are handed their episodes before the first reset, which plays them (queue envs).
        drive_slots(vec, slots, policy.act, stepped, on_reset=lambda: slots.start(start))
    finally:
        vec.close()
    done = [r for r in records if r is not None]
    assert len(done) == len(episodes)
    return EvalResult(done, aggregate(done), trajectories if record_trajectories else None)


class SlotQueues:
    """Which episode each env slot plays next: contiguous runs of the list per slot (episode lists are
    grouped by scene, so a slot builds few scenes), and a slot whose run is used up takes the last
    episode of the longest remaining run, so no slot idles while work is left."""

    def __init__(self, num_episodes: int, num_slots: int) -> None:
        self.runs = [deque(int(i) for i in chunk) for chunk in np.array_split(np.arange(num_episodes), num_slots)]

    def next(self, slot: int) -> int | None:
        if self.runs[slot]:
            return self.runs[slot].popleft()
        longest = max(self.runs, key=len)
        return longest.pop() if longest else None


class EpisodeSlots:
    """The episode each env slot of a vector env of :class:`~autonav.envs.episode_queue.EpisodeQueueEnv`
    is playing, and the one it was handed to play next.

    A queue env starts its next episode at the vector env's own autoreset, so each slot is always handed
    one episode ahead: :meth:`start` once after the first ``reset``, :meth:`finish` whenever a slot's
    episode ends. ``on_start(slot, index)`` is told when a slot starts playing episode ``index`` (e.g. to
    reset the policy's state there). Shared by the batched evaluation and DAgger's batched collection.
    """

    def __init__(self, vec: Any, num_slots: int, num_episodes: int, episode: Callable[[int], Episode]) -> None:
        self.vec, self.episode = vec, episode
        self.queues = SlotQueues(num_episodes, num_slots)
        self.playing: list[int | None] = [self._hand(slot) for slot in range(num_slots)]
        self.pending: list[int | None] = [None] * num_slots

    @property
    def active(self) -> bool:
        """Whether any slot is still playing an episode."""
        return any(index is not None for index in self.playing)

    def start(self, on_start: Callable[[int, int], None]) -> None:
        """Call after the vector env's first ``reset``: the slots play their first episodes."""
        for slot, index in enumerate(self.playing):
            if index is not None:
                on_start(slot, index)
            self.pending[slot] = self._hand(slot)

    def finish(self, slot: int, on_start: Callable[[int, int], None]) -> int:
        """``slot``'s episode ended (its env has autoreset into the pending one): return the ended index."""
        ended = self.playing[slot]
        assert ended is not None, f"slot {slot} was not playing"
        self.playing[slot] = self.pending[slot]
        if self.playing[slot] is not None:
            on_start(slot, self.playing[slot])
            self.pending[slot] = self._hand(slot)
        return ended

    def _hand(self, slot: int) -> int | None:
        """Give ``slot``'s env the episode it plays after the current one (None: idle)."""
        index = self.queues.next(slot)
        self.vec.env_method("assign", self.episode(index) if index is not None else None, indices=[slot])
        return index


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


class RandomActions:
    """Uniformly random motion actions, seeded per episode: the untrained floor of Table 1.

    Here rather than in benchmarks/evidence/compare.py so evaluation workers can unpickle it from any parent
    (a Ray worker's ``__main__`` is not the script).
    """

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def __call__(self, obs: dict[str, Any], state: EvalState) -> int:
        if "rng" not in state.memory:
            state.memory["rng"] = np.random.default_rng([self.seed, zlib.crc32(state.episode.episode_id.encode())])
        return int(state.memory["rng"].integers(state.num_actions))
