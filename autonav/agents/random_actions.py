"""The ``random-actions`` agent kind: uniformly random PointNav actions, the floor every trained agent must
beat - and the smallest kind, the example of docs/interfaces.md's "How to add an agent kind".

``autonav retrain --agent random-actions`` trains nothing: it writes ``agent.pt`` with the task spec of the
config (PointNav, ``retrain.max_steps``, ``retrain.reward``) and the run's seed. ``autonav eval`` plays it;
episode ``e``'s actions depend only on the seed, ``--seed`` and the episode's id.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.agents.registry import RetrainRun, register_agent

if TYPE_CHECKING:
    from autonav.envs.task import TaskSpec
    from autonav.evaluation import EvalResult, EvalRun, EvalState
    from autonav.experiment import ExperimentConfig
    from autonav.retrain.stages import RetrainOutcome
    from autonav.search_space import Architecture

FORMAT = "autonav-random-actions-v1"


@dataclass(frozen=True)
class RandomOptions:
    """No flags of its own (``retrain`` and ``eval`` alike)."""


@dataclass(frozen=True)
class RandomAgent:
    """The agent: the seed it draws from, and the task it acts in."""

    seed: int
    task: dict[str, Any]

    def __call__(self, obs: Mapping[str, Any], state: EvalState) -> int:
        """One uniformly random action (an :data:`autonav.evaluation.Policy`)."""
        import numpy as np

        if "rng" not in state.memory:
            state.memory["rng"] = np.random.default_rng([self.seed, zlib.crc32(state.episode.episode_id.encode())])
        return int(state.memory["rng"].integers(state.num_actions))


def save(path: str | Path, agent: RandomAgent) -> None:
    from autonav.utils.checkpoint import save_checkpoint

    save_checkpoint(path, {"format": FORMAT, "seed": agent.seed, "task": agent.task})


def load(path: str | Path, state: Mapping[str, Any] | None = None) -> RandomAgent:
    from autonav.utils.checkpoint import load_checkpoint

    state = state if state is not None else load_checkpoint(path)
    return RandomAgent(seed=int(state["seed"]), task=dict(state["task"]))


def task_spec(agent: RandomAgent, where: str) -> TaskSpec:
    from autonav.envs.task import TaskSpec

    return TaskSpec.parse(agent.task, where)


def build(arch: Architecture, config: ExperimentConfig, options: RandomOptions | None = None) -> RandomAgent:
    from autonav.retrain.evaluate import task_spec as retrain_task

    return RandomAgent(seed=config.seed, task=retrain_task(config.sim, config.retrain).to_dict())


def retrain(arch: Architecture, config: ExperimentConfig, run: RetrainRun, options: RandomOptions) -> RetrainOutcome:
    """Write ``agent.pt``: there is nothing to train."""
    from autonav.errors import ConfigError
    from autonav.retrain.stages import RetrainOutcome
    from autonav.utils.checkpoint import atomic_write_json

    if run.stages not in (None, "write"):
        raise ConfigError(f"--stages: the random-actions agent has one stage, write; got {run.stages!r}")
    path = Path(run.out) / "agent.pt"
    if path.is_file() and not run.resume:
        raise ConfigError(f"{path} exists; use another --out (or --resume)")
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        save(path, build(arch, config, options))
        atomic_write_json(path.parent / "retrain_summary.json", {"agent": "random-actions", "seed": config.seed})
    return RetrainOutcome(out_dir=Path(run.out), arch_string="random-actions", params=0, macs=0, stages_run=["write"],
                          stages_skipped=[], stage_reached="write", agent_path=path)


class RandomEvaluation:
    """The agent set up for `autonav eval` (an :class:`~autonav.evaluation.Evaluation`)."""

    label, mode = "random actions", "sampled"

    def __init__(self, agent: RandomAgent, task: TaskSpec, run: EvalRun) -> None:
        self.task, self.run_settings = task, run
        self.agent = RandomAgent(agent.seed * 1_000_003 + run.seed, agent.task)  # --seed draws other actions

    def run(self, episodes: Sequence[Any], progress: Callable[[int], None] | None) -> EvalResult:
        from autonav.evaluation import evaluate

        return evaluate(self.agent, episodes, self.task.task, self.task.env_config(), split=self.run_settings.split,
                        num_workers=self.run_settings.workers, progress=progress)

    def pictures(self, episodes: Sequence[Any], result: EvalResult, out: Path) -> dict[str, list[str]]:
        return {}

    def fields(self, result: EvalResult) -> dict[str, Any]:
        return {"mode": self.mode, "agent_seed": self.agent.seed}

    def console(self, result: EvalResult, num_episodes: int, seconds: float, load: Any) -> tuple[str, list[str]]:
        return f"random actions: {num_episodes} {self.run_settings.split} episodes, {seconds:.1f} s", []


def evaluator(agent: RandomAgent, task: TaskSpec, options: RandomOptions, run: EvalRun) -> RandomEvaluation:
    return RandomEvaluation(agent, task, run)


KIND = register_agent(
    "random-actions", summary="uniformly random PointNav actions, trains nothing (the floor; the smallest kind)",
    formats=(FORMAT,), retrain_options=RandomOptions, eval_options=RandomOptions, build=build, save=save, load=load,
    task_spec=task_spec, retrain=retrain, evaluator=evaluator, stages=("write",))

__all__ = ["FORMAT", "KIND", "RandomAgent", "RandomEvaluation", "RandomOptions"]
