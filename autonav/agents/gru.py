"""The ``gru`` agent kind: the PointNav GRU policy on a frozen encoder (seed §3.1; :mod:`autonav.retrain`).

Its ``agent.pt`` is :mod:`autonav.retrain.agent`'s format (``autonav-agent``); `autonav retrain --agent gru`
runs :func:`autonav.retrain.stages.run_retrain`, `autonav eval` scores it with
:class:`autonav.retrain.evaluate.GruEvaluation`. Heavy modules are imported when a function runs, so the
registry (and ``autonav --help``) stays cheap.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.agents.registry import RetrainRun, option, register_agent
from autonav.errors import ConfigError
from autonav.utils.threads import EVAL_ENVS

if TYPE_CHECKING:
    from autonav.envs.task import TaskSpec
    from autonav.evaluation import EvalRun
    from autonav.experiment import ExperimentConfig
    from autonav.retrain.agent import TrainedAgent
    from autonav.retrain.evaluate import GruEvaluation
    from autonav.retrain.stages import RetrainOutcome
    from autonav.search_space import Architecture

FORMAT = "autonav-agent"


@dataclass
class GruRetrainOptions:
    """The `autonav retrain` flags only the GRU agent takes."""

    blind: bool = option(False, "--blind", "the control agent, whose encoder sees only zeros")
    inherit_supernet: str | None = option(None, "--inherit-supernet",
                                          "take the encoder's weights from RUN_DIR/stage1/encoder.pt instead of "
                                          "Stage 1", metavar="RUN_DIR")


@dataclass
class GruEvalOptions:
    """The `autonav eval` flags only the GRU agent takes."""

    temperature: float | None = option(None, "--temperature",
                                       "sample from softmax(logits / T) (default: as the agent was validated, its "
                                       "retrain.temperature; 0 = argmax)", type=float)
    envs: int = option(EVAL_ENVS, "--envs",
                       "envs stepped side by side by the workers, with one batched forward per step "
                       f"(default {EVAL_ENVS}; 0: each worker plays whole episodes one at a time)", type=int)

    def __post_init__(self) -> None:
        if self.envs < 0:
            raise ConfigError(f"--envs: expected >= 0, got {self.envs}")


def build(arch: Architecture, config: ExperimentConfig, options: GruRetrainOptions | None = None) -> TrainedAgent:
    """A fresh, untrained agent as a retrain of ``config`` starts it: the retrain's own constructors (new
    encoder and policy seeded by ``config.seed``), stage ``"init"``, the retrain's task spec and temperature."""
    from autonav.retrain.evaluate import task_spec
    from autonav.retrain.stages import fresh_encoder, fresh_policy, make_agent

    options = options or GruRetrainOptions()
    encoder = fresh_encoder(arch, config.encoder.feature_dim, config.seed)
    agent = make_agent(arch, config, encoder, fresh_policy(encoder, config.retrain, config.seed), blind=options.blind,
                       stage="init", provenance={})
    agent.task, agent.temperature = task_spec(config.sim, config.retrain), config.retrain.temperature
    return agent


def save(path: str | Path, agent: TrainedAgent) -> None:
    from autonav.retrain.agent import save_agent

    save_agent(path, agent)


def load(path: str | Path, state: Mapping[str, Any] | None = None) -> TrainedAgent:
    from autonav.retrain.agent import load_agent

    return load_agent(path, state)


def task_spec(agent: TrainedAgent, where: str) -> TaskSpec:
    from autonav.retrain.evaluate import agent_task

    return agent_task(agent, where)


def retrain(arch: Architecture, config: ExperimentConfig, run: RetrainRun,
            options: GruRetrainOptions) -> RetrainOutcome:
    """`autonav retrain --agent gru`: aux -> BC -> DAgger -> PPO in ``run.out``."""
    from autonav.retrain.stages import parse_stages, run_retrain
    from autonav.utils.run_folder import claim_run_folder

    stages = parse_stages(run.stages, options.blind, options.inherit_supernet is not None)
    with claim_run_folder(run.out, "retrain"):
        return run_retrain(arch, config, run.out, stages=stages, blind=options.blind,
                           inherit_supernet=options.inherit_supernet, data_dir=run.data_dir, resume=run.resume,
                           progress=run.progress)


def evaluator(agent: TrainedAgent, task: TaskSpec, options: GruEvalOptions, run: EvalRun) -> GruEvaluation:
    from autonav.retrain.evaluate import GruEvaluation

    return GruEvaluation(agent, task, run, temperature=options.temperature, envs=options.envs)


KIND = register_agent(
    "gru", summary="the PointNav GRU policy on the frozen encoder (default)", formats=(FORMAT,),
    retrain_options=GruRetrainOptions, eval_options=GruEvalOptions, build=build, save=save, load=load,
    task_spec=task_spec, retrain=retrain, evaluator=evaluator,
    stages=("aux", "bc", "dagger", "ppo"))  # autonav.retrain.config.STAGES (that module imports torch)

__all__ = ["FORMAT", "GruEvalOptions", "GruRetrainOptions", "KIND", "build", "evaluator", "load", "retrain", "save",
           "task_spec"]
