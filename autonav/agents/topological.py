"""The ``topological`` agent kind: the ImageNav topological-memory agent with the architecture as its visual
encoder F_vis (:mod:`autonav.topological`).

Its ``agent.pt`` is :mod:`autonav.topological.checkpoint`'s format (``autonav-topological-agent``); `autonav
retrain --agent topological` runs :func:`autonav.topological.stages.run_topological_retrain`, `autonav eval`
scores it with :class:`autonav.topological.cli.TopologicalEvaluation`. Heavy modules are imported when a
function runs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.agents.registry import RetrainRun, option, register_agent
from autonav.errors import ArchitectureError, ConfigError

if TYPE_CHECKING:
    from autonav.envs.task import TaskSpec
    from autonav.evaluation import EvalRun
    from autonav.retrain.stages import RetrainOutcome
    from autonav.experiment import ExperimentConfig
    from autonav.search_space import Architecture
    from autonav.sim.simulator import SimConfig
    from autonav.topological.checkpoint import TopologicalCheckpoint
    from autonav.topological.cli import TopologicalEvaluation
    from autonav.topological.config import TopologicalConfig

FORMAT = "autonav-topological-agent"


@dataclass
class TopologicalRetrainOptions:
    """The `autonav retrain` flags only the topological agent takes."""

    no_memory: bool = option(False, "--no-memory",
                             "the memory-less baseline (same actor and recurrent cell, no graph)")
    vis_from: str | None = option(None, "--vis-from",
                                  "adopt F_vis's Stage 1 from RUN_DIR/aux/encoder.pt (e.g. a PointNav retrain of "
                                  "the same architecture) instead of training it", metavar="RUN_DIR")
    loc_from: str | None = option(None, "--loc-from", "adopt the localisation network of another topological run",
                                  metavar="RUN_DIR")
    loc_arch: str | None = option(None, "--loc-arch",
                                  "architecture JSON of the localisation network's CNN (default: the SplitNet "
                                  "baseline)")

    def __post_init__(self) -> None:
        if self.loc_arch and self.no_memory:
            raise ConfigError("--loc-arch: the memory-less agent (--no-memory) has no localisation network")


@dataclass
class TopologicalEvalOptions:
    """The `autonav eval` flags only the topological agent takes."""

    max_nodes: str | None = option(None, "--max-nodes",
                                   "node limit N of the graph memory for this evaluation (an integer or 'inf'; "
                                   "default: as trained)")
    stop: str | None = option(None, "--stop", "who calls STOP: 'policy' or 'goal_head' (the goal-reached head; "
                              "default: as trained)")
    stop_threshold: float | None = option(None, "--stop-threshold",
                                          "STOP when the goal-reached head's probability exceeds this (0..1; "
                                          "default: as trained)", type=float)


def _loc_architecture(options: TopologicalRetrainOptions, sim: SimConfig) -> Architecture | None:
    """``--loc-arch`` loaded and checked against the frames ``sim`` renders (None: the retrain's default)."""
    from autonav.retrain.stages import check_architecture
    from autonav.search_space import load_architecture

    if not options.loc_arch:
        return None
    loc_arch = load_architecture(options.loc_arch)
    try:
        check_architecture(loc_arch, sim)
    except ArchitectureError as err:
        raise ArchitectureError(f"{options.loc_arch}: {err}") from None
    return loc_arch


def build(arch: Architecture, config: ExperimentConfig,
          options: TopologicalRetrainOptions | None = None) -> TopologicalCheckpoint:
    """A fresh, untrained agent as a retrain of ``config`` builds it (the retrain's own constructors, stage
    ``"init"``), with its task spec."""
    from autonav.topological.stages import checkpoint_of, fresh_agent, loc_architecture

    options = options or TopologicalRetrainOptions()
    memory = not options.no_memory
    loc_arch = loc_architecture(_loc_architecture(options, config.sim), config.sim, memory)
    ckpt = checkpoint_of(fresh_agent(arch, loc_arch, config, memory), arch, loc_arch, config, "init", {})
    ckpt.task = task_spec_of(config.topological, config.sim)
    return ckpt


def task_spec_of(topological: TopologicalConfig, sim: SimConfig) -> TaskSpec:
    """The ImageNav task spec of an experiment's ``topological`` section, rendered with ``sim``."""
    from autonav.envs.task import TaskSpec

    return TaskSpec.from_env_config(topological.task.env_config(sim))


def save(path: str | Path, ckpt: TopologicalCheckpoint) -> None:
    from autonav.topological.checkpoint import save_topological_agent

    save_topological_agent(path, ckpt)


def load(path: str | Path, state: Mapping[str, Any] | None = None) -> TopologicalCheckpoint:
    from autonav.topological.checkpoint import load_topological_agent

    return load_topological_agent(path, dict(state) if state is not None else None)


def task_spec(ckpt: TopologicalCheckpoint, where: str) -> TaskSpec:
    from autonav.errors import CheckpointError

    task = ckpt.task_spec(where)
    if task.task != "imagenav":
        raise CheckpointError(f"{where}: a topological agent's task must be imagenav, got {task.task!r}")
    size = (task.sim.height, task.sim.width)
    if tuple(ckpt.vis_arch.image_size) != size:
        raise CheckpointError(f"{where}: the agent's F_vis takes {list(ckpt.vis_arch.image_size)} images but its "
                              f"config renders {list(size)} (sim.height, sim.width)")
    return task


def retrain(arch: Architecture, config: ExperimentConfig, run: RetrainRun,
            options: TopologicalRetrainOptions) -> RetrainOutcome:
    """`autonav retrain --agent topological`: aux -> loc -> il -> dagger -> ppo in ``run.out``."""
    from autonav.topological.stages import parse_topological_stages, run_topological_retrain
    from autonav.utils.run_folder import claim_run_folder

    from autonav.utils.distributed import context

    if context().distributed:
        raise ConfigError("--agent topological: its stages run in one process (one memory graph for all envs); "
                          "start it without torchrun")
    memory = not options.no_memory
    loc_arch = _loc_architecture(options, config.sim)
    stages = parse_topological_stages(run.stages, memory)
    with claim_run_folder(run.out, "retrain-topological"):
        return run_topological_retrain(arch, config, run.out, stages=stages, memory=memory, loc_arch=loc_arch,
                                       data_dir=run.data_dir, vis_from=options.vis_from, loc_from=options.loc_from,
                                       resume=run.resume, progress=run.progress)


def evaluator(ckpt: TopologicalCheckpoint, task: TaskSpec, options: TopologicalEvalOptions,
              run: EvalRun) -> TopologicalEvaluation:
    from autonav.topological.cli import TopologicalEvaluation

    return TopologicalEvaluation(ckpt, task, run, max_nodes=options.max_nodes, stop=options.stop,
                                 stop_threshold=options.stop_threshold)


KIND = register_agent(
    "topological", summary="the ImageNav topological-memory agent with this architecture as its visual encoder F_vis",
    formats=(FORMAT,), retrain_options=TopologicalRetrainOptions, eval_options=TopologicalEvalOptions, build=build,
    save=save, load=load, task_spec=task_spec, retrain=retrain, evaluator=evaluator,
    stages=("aux", "loc", "il", "dagger", "ppo"))  # autonav.topological.config.STAGES (that module imports torch)

__all__ = ["FORMAT", "KIND", "TopologicalEvalOptions", "TopologicalRetrainOptions", "build", "evaluator", "load",
           "retrain", "save", "task_spec", "task_spec_of"]
