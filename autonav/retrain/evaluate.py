"""Scoring a trained agent: episodes, the evaluation run, and the report `autonav eval` writes.

Everything goes through :func:`autonav.evaluation.evaluate` (the one evaluation loop every command uses);
this module adds the agent as a policy (:class:`~autonav.retrain.agent.AgentPolicy`), the task settings
the agent was trained with (its :class:`~autonav.envs.task.TaskSpec`, read from ``agent.pt`` without any
experiment config: :func:`agent_task`), and the aggregation of the records: means with 95% CIs overall, per
difficulty band and per episode (:func:`summarize`).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.envs import PointNavConfig
from autonav.envs.task import TaskSpec
from autonav.episodes import BANDS, Episode, generate_episodes, scene_ids_of
from autonav.errors import CheckpointError, ConfigError, EpisodeError
from autonav.evaluation import EvalResult, evaluate, evaluate_batched
from autonav.metrics import EpisodeMetrics, aggregate, aggregate_by
from autonav.retrain.agent import AgentPolicy, BatchedAgentPolicy, TrainedAgent, check_image_size, legacy_temperature
from autonav.sim.simulator import SimConfig
from autonav.sim.splits import parse_scene_id, split_of

if TYPE_CHECKING:
    from autonav.evaluation import EvalRun
    from autonav.retrain.config import RetrainConfig

HEADLINE: tuple[str, ...] = ("success", "spl", "soft_spl", "distance_to_goal", "path_length", "collisions")
"""The metrics `autonav eval` reports (and validation logs), in this order."""


def task_config(sim: SimConfig, retrain: RetrainConfig) -> PointNavConfig:
    """PointNav settings of a retrain: the experiment's camera, the retrain's step limit and reward (AN-Eq. 1)."""
    return PointNavConfig(sim=sim, max_steps=retrain.max_steps, reward=retrain.reward)


def task_spec(sim: SimConfig, retrain: RetrainConfig) -> TaskSpec:
    """The task spec of a retrain (what its ``agent.pt`` stores): :func:`task_config` as plain settings."""
    return TaskSpec.from_env_config(task_config(sim, retrain))


def agent_task(agent: TrainedAgent, where: str) -> TaskSpec:
    """The task ``agent`` was trained for (from its ``agent.pt``; no experiment config is parsed), checked
    against its encoder's input size."""
    task = agent.task_spec(where)
    if task.task != "pointnav":
        raise CheckpointError(f"{where}: a GRU agent's task must be pointnav, got {task.task!r}")
    check_image_size(agent, task.sim.height, task.sim.width, where)
    return task


def make_episodes(split: str, num: int, seed: int, sim: SimConfig, bands: Sequence[str] = tuple(BANDS),
                  episodes_per_scene: int = 10) -> list[Episode]:
    """``num`` PointNav episodes on ``split``'s scenes rendered with ``sim``, bands balanced, deterministic in
    ``seed``."""
    return generate_episodes(split, num, seed=seed, bands=list(bands), episodes_per_scene=episodes_per_scene,
                             sim_config=sim)


def check_split(episodes: Sequence[Episode], split: str, source: str) -> None:
    """Refuse episodes whose scenes are not in ``split`` (evaluating on training scenes by mistake)."""
    for ep in episodes:
        actual = split_of(parse_scene_id(ep.scene_id))
        if actual != split:
            raise EpisodeError(f"{source}: episode {ep.episode_id} is in scene {ep.scene_id} of split {actual!r}, "
                               f"not {split!r} (pass --split {actual} to evaluate there)")


def scene_record(args: argparse.Namespace, episodes: Sequence[Episode]) -> dict[str, object]:
    """What results.json says about the scenes behind the score: which, and how they were chosen."""
    return {"scenes": scene_ids_of(episodes), "scene_offset": args.scene_offset,
            "episodes_per_scene": args.episodes_per_scene}


def evaluate_agent(
    agent: TrainedAgent,
    episodes: Sequence[Episode],
    task: PointNavConfig,
    *,
    temperature: float = 0.0,
    workers: int = 0,
    envs: int = 0,
    seed: int = 0,
    split: str = "test",
    record_trajectories: bool = False,
    progress: Callable[[int], None] | None = None,
    groups: int = 1,
) -> EvalResult:
    """Run ``agent`` on ``episodes``: argmax at ``temperature`` 0, else actions sampled at that temperature.

    ``envs > 0`` takes the batched path (:func:`~autonav.evaluation.evaluate_batched`): ``envs`` envs
    stepped by ``workers`` processes (0: in this one) and one batched forward per step here, pipelined
    over ``groups`` env groups. ``envs == 0`` plays whole episodes in ``workers`` processes, one env and
    one forward per step each.
    """
    if envs > 0:
        batched = BatchedAgentPolicy(agent, temperature=temperature, seed=seed)
        return evaluate_batched(batched, episodes, "pointnav", task, split=split, num_envs=envs, num_workers=workers,
                                record_trajectories=record_trajectories, progress=progress, groups=groups)
    policy = AgentPolicy.from_agent(agent, temperature=temperature, seed=seed)
    return evaluate(policy, episodes, "pointnav", task, split=split, num_workers=workers,
                    record_trajectories=record_trajectories, progress=progress)


def acting_temperature(deterministic: bool | None, temperature: float | None,
                       validated: float | Mapping[str, Any] | None) -> float:
    """The evaluation's action rule: 0 (argmax) or a sampling temperature.

    ``deterministic`` True (``--deterministic``) is 0, False (``--sampled``) is ``temperature`` or 1; with
    neither, ``temperature`` (``--temperature``) or the agent's own: ``validated`` is its validated
    temperature, or a format-1 config tree whose ``retrain.temperature`` it is (agents written before that
    setting existed were validated argmax).
    """
    if temperature is not None:
        if deterministic:
            raise ConfigError("--temperature: not with --deterministic (argmax)")
        if not 0.0 <= temperature <= 10.0:
            raise ConfigError(f"--temperature: expected 0 (argmax) or a value in (0, 10], got {temperature}")
        return float(temperature)
    if deterministic is True:
        return 0.0
    if deterministic is False:
        return 1.0
    return float(validated) if isinstance(validated, (int, float)) else legacy_temperature(validated)


class GruEvaluation:
    """A GRU agent set up for `autonav eval` (an :class:`~autonav.evaluation.Evaluation`): PointNav
    episodes, argmax or sampled actions, trajectory maps."""

    def __init__(self, agent: TrainedAgent, task: TaskSpec, run: EvalRun, *, temperature: float | None = None,
                 envs: int = 0) -> None:
        self.agent, self.task, self.run_settings, self.envs = agent, task, run, envs
        self.temperature = acting_temperature(run.deterministic, temperature, agent.acting_temperature())
        self.mode = "deterministic" if self.temperature == 0 else "sampled"
        self.label = f"{agent.arch.to_string()} ({agent.stage})"

    def run(self, episodes: Sequence[Episode], progress: Callable[[int], None] | None) -> EvalResult:
        run = self.run_settings
        return evaluate_agent(self.agent, episodes, self.task.env_config(), temperature=self.temperature,
                              workers=run.workers, envs=self.envs, seed=run.seed, split=run.split,
                              record_trajectories=run.maps > 0, progress=progress)

    def pictures(self, episodes: Sequence[Episode], result: EvalResult, out: Path) -> dict[str, list[str]]:
        from autonav.retrain.plots import save_trajectory_maps

        maps = save_trajectory_maps(episodes, result.records, result.trajectories or {}, self.task.sim,
                                    out.with_name(f"{out.stem}_maps"), self.run_settings.maps,
                                    self.task.success_distance)
        return {"maps": [str(p) for p in maps]}

    def fields(self, result: EvalResult) -> dict[str, Any]:
        agent = self.agent
        return {"arch_string": agent.arch.to_string(), "stage": agent.stage, "blind": agent.blind,
                "mode": self.mode, "temperature": self.temperature}

    def console(self, result: EvalResult, num_episodes: int, seconds: float, load: Any) -> tuple[str, list[str]]:
        agent, run = self.agent, self.run_settings
        return (f"{agent.arch.to_string()} after {agent.stage}{' (blind)' if agent.blind else ''}: {num_episodes} "
                f"{run.split} episodes, {self.mode} actions, {seconds:.1f} s with {run.workers} workers "
                f"(load average {load})"), []


def summarize(records: Sequence[EpisodeMetrics | Mapping[str, Any]]) -> dict[str, Any]:
    """``{"summary", "by_difficulty", "episodes"}``: mean / 95% CI overall and per band, and the raw rows.

    Per-band entries follow :data:`autonav.episodes.BANDS` order; bands with no episode are left out.
    """
    rows = [r.as_dict() if isinstance(r, EpisodeMetrics) else dict(r) for r in records]
    by_band = aggregate_by(rows, "difficulty")
    order = [b for b in BANDS if b in by_band] + sorted(b for b in by_band if b not in BANDS)
    return {"summary": aggregate(rows), "by_difficulty": {b: by_band[b] for b in order}, "episodes": rows}


def headline(summary: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Just the means of the :data:`HEADLINE` metrics (for TensorBoard and validation histories)."""
    return {name: float(summary[name]["mean"]) for name in HEADLINE if name in summary}


def format_table(report: Mapping[str, Any]) -> str:
    """The console table: one row per band and one for all episodes, mean ± 95% CI of each metric."""
    head = f"{'episodes':<10}{'n':>5}" + "".join(f"{name:>22}" for name in HEADLINE)
    lines = [head]
    groups = [*report["by_difficulty"].items(), ("all", report["summary"])]
    for name, summary in groups:
        n = int(next(iter(summary.values()))["n"]) if summary else 0
        cells = []
        for metric in HEADLINE:
            m = summary.get(metric)
            if m is None or m["mean"] is None:
                cells.append(f"{'-':>22}")
                continue
            ci = "" if m["ci95"] is None or math.isnan(m["ci95"]) else f" ± {m['ci95']:.3f}"
            cells.append(f"{m['mean']:.3f}{ci}".rjust(22))
        lines.append(f"{name:<10}{n:>5}" + "".join(cells))
    return "\n".join(lines)


__all__ = ["HEADLINE", "GruEvaluation", "acting_temperature", "agent_task", "check_split",
           "evaluate_agent", "format_table", "headline", "make_episodes", "scene_record", "summarize",
           "task_config", "task_spec"]
