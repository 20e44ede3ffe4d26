"""The ``dsac`` agent kind: the target-driven deep siamese actor-critic (:mod:`autonav.dsac`) with the
architecture as its siamese trunk, trained on fixed scenes and targets.

Its ``agent.pt`` is :mod:`autonav.dsac.agent`'s format (``autonav-dsac-agent``); `autonav retrain --agent dsac`
runs :func:`autonav.dsac.stages.run_dsac_retrain` (stages ``dagger``, ``a2c``); `autonav eval` scores it with
:class:`DSACEvaluation` on episodes in its training scenes (the retrain writes held-out starts to its targets in
``RUN/episodes/eval.json.gz``: ``autonav eval --checkpoint RUN/agent.pt --episodes-file RUN/episodes/eval.json.gz
--split train``), reporting Success, SPL and the path length against the shortest path. Heavy modules are
imported when a function runs.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.agents.registry import RetrainRun, register_agent
from autonav.errors import ConfigError

if TYPE_CHECKING:
    from autonav.dsac.agent import DSACAgent
    from autonav.envs.task import TaskSpec
    from autonav.evaluation import EvalResult, EvalRun
    from autonav.experiment import ExperimentConfig
    from autonav.retrain.stages import RetrainOutcome
    from autonav.search_space import Architecture

FORMAT = "autonav-dsac-agent"
EVAL_SLOTS = 8
"""Episodes the dsac evaluation plays side by side (one batched forward per step)."""


@dataclass
class DSACRetrainOptions:
    """No flags of its own: everything is in the config's ``dsac:`` section."""


@dataclass
class DSACEvalOptions:
    """No flags of its own: ``--deterministic`` / ``--sampled`` choose the action rule (default: as validated,
    ``dsac.temperature``), and the episodes play :data:`EVAL_SLOTS` side by side."""


def build(arch: Architecture, config: ExperimentConfig, options: DSACRetrainOptions | None = None) -> DSACAgent:
    """A fresh, untrained agent as a retrain of ``config`` starts it (its targets resolved from the config)."""
    from autonav.dsac.stages import DSACRetrain

    run = DSACRetrain(arch, config, Path("."), progress=False)
    try:
        return run.fresh()
    finally:
        run.close()


def save(path: str | Path, agent: DSACAgent) -> None:
    from autonav.dsac.agent import save_dsac_agent

    save_dsac_agent(path, agent)


def load(path: str | Path, state: Mapping[str, Any] | None = None) -> DSACAgent:
    from autonav.dsac.agent import load_dsac_agent

    return load_dsac_agent(path, state)


def task_spec(agent: DSACAgent, where: str) -> TaskSpec:
    from autonav.errors import CheckpointError

    task = agent.task
    if task.task != "imagenav" or task.use_stop or not task.goal_depth:
        raise CheckpointError(f"{where}: a dsac agent's task must be ImageNav without STOP, with an RGB-D goal")
    size = (task.sim.height, task.sim.width)
    if tuple(agent.arch.image_size) != size:
        raise CheckpointError(f"{where}: the agent's trunk takes {list(agent.arch.image_size)} images but its task "
                              f"renders {list(size)} (sim.height, sim.width)")
    return task


def retrain(arch: Architecture, config: ExperimentConfig, run: RetrainRun,
            options: DSACRetrainOptions) -> RetrainOutcome:
    """`autonav retrain --agent dsac`: dagger -> a2c in ``run.out`` (each with a budget in the config)."""
    from autonav.dsac.stages import parse_dsac_stages, run_dsac_retrain
    from autonav.utils.distributed import context
    from autonav.utils.run_folder import claim_run_folder

    if context().distributed:
        raise ConfigError("--agent dsac: its stages run in one process; start it without torchrun")
    if run.data_dir is not None:
        raise ConfigError("--data-dir: the dsac agent keeps its DAgger samples in its run folder; leave it out")
    stages = parse_dsac_stages(run.stages, config.dsac)
    with claim_run_folder(run.out, "retrain"):
        return run_dsac_retrain(arch, config, run.out, stages=stages, resume=run.resume, progress=run.progress)


class DSACEvaluation:
    """The agent set up for `autonav eval` (an :class:`~autonav.evaluation.Evaluation`)."""

    label = "dsac"

    def __init__(self, agent: DSACAgent, task: TaskSpec, run: EvalRun, envs: int = EVAL_SLOTS) -> None:
        from autonav.retrain.evaluate import acting_temperature

        self.agent, self.task, self.run_settings, self.envs = agent, task, run, envs
        self.temperature = acting_temperature(run.deterministic, None, agent.temperature)
        self.mode = "deterministic" if self.temperature == 0 else "sampled"

    def run(self, episodes: Sequence[Any], progress: Callable[[int], None] | None) -> EvalResult:
        from autonav.dsac.evaluate import evaluate_dsac

        return evaluate_dsac(self.agent.model, episodes, self.task.env_config(), temperature=self.temperature,
                             seed=self.run_settings.seed, envs=self.envs, workers=self.run_settings.workers,
                             split=self.run_settings.split, progress=progress, where=self.run_settings.checkpoint)

    def pictures(self, episodes: Sequence[Any], result: EvalResult, out: Path) -> dict[str, list[str]]:
        return {}

    def fields(self, result: EvalResult) -> dict[str, Any]:
        from autonav.dsac.evaluate import path_summary

        return {"mode": self.mode, "temperature": self.temperature, "stage": self.agent.stage,
                "arch_string": self.agent.arch.to_string(), "head": self.agent.model.head_kind,
                "heads": list(self.agent.scenes), "targets": [t.to_dict() for t in self.agent.targets],
                "path_length": path_summary(result.records)}

    def console(self, result: EvalResult, num_episodes: int, seconds: float, load: Any) -> tuple[str, list[str]]:
        from autonav.dsac.evaluate import path_summary

        paths = path_summary(result.records)
        steps, ref = paths["steps"], paths["expert_steps"]
        first = (f"dsac agent ({self.agent.model.head_kind} heads, stage {self.agent.stage}, {self.mode}): "
                 f"{num_episodes} episodes, {seconds:.1f} s")
        unsolved = paths["expert_failures"]
        note = f"; {unsolved} episodes the expert did not finish left out" if unsolved else ""
        return first, [f"path length {steps['mean']:.1f} ± {steps['ci95']:.1f} steps against the shortest path's "
                       f"{ref['mean']:.1f} ± {ref['ci95']:.1f} (ratio {paths['path_ratio']:.2f}; failures count "
                       f"{self.task.max_steps}{note})"]


def evaluator(agent: DSACAgent, task: TaskSpec, options: DSACEvalOptions, run: EvalRun) -> DSACEvaluation:
    return DSACEvaluation(agent, task, run)


KIND = register_agent(
    "dsac", summary="the target-driven siamese actor-critic on fixed scenes and targets (DAgger, symmetry, A2C)",
    formats=(FORMAT,), retrain_options=DSACRetrainOptions, eval_options=DSACEvalOptions, build=build, save=save,
    load=load, task_spec=task_spec, retrain=retrain, evaluator=evaluator,
    stages=("dagger", "a2c"))  # autonav.dsac.config.STAGES

__all__ = ["DSACEvalOptions", "DSACEvaluation", "DSACRetrainOptions", "FORMAT", "KIND", "build", "evaluator", "load",
           "retrain", "save", "task_spec"]
