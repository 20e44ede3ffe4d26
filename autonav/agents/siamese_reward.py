"""The ``siamese-reward`` agent kind: image-goal navigation with no localisation, a DQN rewarded by a Siamese
CNN's visual distance to the goal picture (seed ``siamese-reward-mapless-navigation``; :mod:`autonav.siamese`).

`autonav retrain --agent siamese-reward` runs :func:`autonav.siamese.stages.run_siamese_retrain` (stages
``scnn`` -> ``dqn``; ``--oracle-reward`` trains on the simulator's ``1 / geodesic`` instead, with no scnn
stage); ``agent.pt`` is :mod:`autonav.siamese.agent`'s format; `autonav eval` plays it epsilon-greedy
(:class:`autonav.siamese.evaluate.SiameseEvaluation`). The ``--arch`` JSON is the backbone of whichever
network the config's ``siamese.scnn.backbone`` / ``siamese.dqn.backbone`` set to ``arch`` (by default
neither: the seed's own networks). Heavy modules are imported when a function runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.agents.registry import RetrainRun, option, register_agent
from autonav.errors import ConfigError
from autonav.siamese.config import STAGES

if TYPE_CHECKING:
    from autonav.envs.task import TaskSpec
    from autonav.evaluation import EvalRun
    from autonav.experiment import ExperimentConfig
    from autonav.retrain.stages import RetrainOutcome
    from autonav.search_space import Architecture
    from autonav.siamese.agent import SiameseAgent
    from autonav.siamese.evaluate import SiameseEvaluation

FORMAT = "autonav-siamese-reward-v1"  # autonav.siamese.agent.FORMAT (that module imports torch)


@dataclass
class SiameseRetrainOptions:
    """The `autonav retrain` flags only the siamese-reward agent takes."""

    oracle_reward: bool = option(False, "--oracle-reward",
                                 "reward the DQN with 1 / geodesic distance from the simulator (the oracle the "
                                 "learned reward is compared with; no scnn stage)")
    scnn_from: str | None = option(None, "--scnn-from",
                                   "adopt a trained SCNN (a siamese-reward RUN_DIR or its scnn/scnn.pt) instead of "
                                   "training one", metavar="PATH")

    def __post_init__(self) -> None:
        if self.oracle_reward and self.scnn_from:
            raise ConfigError("--scnn-from: an --oracle-reward agent has no SCNN")


@dataclass
class SiameseEvalOptions:
    """The `autonav eval` flags only the siamese-reward agent takes."""

    epsilon: float | None = option(None, "--epsilon",
                                   "probability of a uniformly random action at each step (default: the agent's, "
                                   "chosen on its validation episodes; --deterministic is 0)", type=float)

    def __post_init__(self) -> None:
        if self.epsilon is not None and not (math.isfinite(self.epsilon) and 0.0 <= self.epsilon <= 1.0):
            raise ConfigError(f"--epsilon: expected a probability in [0, 1], got {self.epsilon}")


def build(arch: Architecture, config: ExperimentConfig, options: SiameseRetrainOptions | None = None) -> SiameseAgent:
    """A fresh, untrained agent as the retrain of ``config`` builds it (its DQN before the first update)."""
    import torch

    from autonav.siamese.agent import SiameseAgent
    from autonav.siamese.networks import QValues, build_scnn
    from autonav.siamese.stages import SiameseRetrain

    options = options or SiameseRetrainOptions()
    retrain = SiameseRetrain(arch, config, Path("."), oracle=options.oracle_reward, progress=False)
    with torch.random.fork_rng():
        torch.manual_seed(config.seed)
        q = QValues(retrain.q_spec)
        scnn = build_scnn(retrain.scnn_spec) if retrain.scnn_spec is not None else None
    reward = {"mode": "oracle" if options.oracle_reward else "learned",
              **{k: getattr(config.siamese.reward, k) for k in ("threshold", "max_reward", "success_reward")}}
    return SiameseAgent(task=retrain.task_spec(), q_spec=retrain.q_spec, q_state=q.state_dict(), reward=reward,
                        scnn_spec=retrain.scnn_spec, scnn_state=scnn.state_dict() if scnn is not None else None,
                        epsilon=config.siamese.dqn.eval_epsilon or 0.0, stage="init", seed=config.seed)


def save(path: str | Path, agent: SiameseAgent) -> None:
    from autonav.siamese.agent import save_siamese_agent

    save_siamese_agent(path, agent)


def load(path: str | Path, state: Mapping[str, Any] | None = None) -> SiameseAgent:
    from autonav.siamese.agent import load_siamese_agent

    return load_siamese_agent(path, state)


def task_spec(agent: SiameseAgent, where: str) -> TaskSpec:
    from autonav.envs.task import TaskSpec
    from autonav.errors import CheckpointError

    task = TaskSpec.parse(agent.task, where)
    if task.task != "imagenav" or task.use_stop:
        raise CheckpointError(f"{where}: a siamese-reward agent's task is ImageNav without STOP, got {task.task!r} "
                              f"with use_stop={task.use_stop}")
    if [task.sim.height, task.sim.width] != list(agent.q_spec["image_size"]):
        raise CheckpointError(f"{where}: the Q-network reads {agent.q_spec['image_size']} images but the task renders "
                              f"{[task.sim.height, task.sim.width]}")
    return task


def retrain(arch: Architecture, config: ExperimentConfig, run: RetrainRun,
            options: SiameseRetrainOptions) -> RetrainOutcome:
    """`autonav retrain --agent siamese-reward`: scnn -> dqn in ``run.out``."""
    from autonav.siamese.stages import parse_siamese_stages, run_siamese_retrain
    from autonav.utils.distributed import context
    from autonav.utils.run_folder import claim_run_folder

    if context().distributed:
        raise ConfigError("--agent siamese-reward: SB3's DQN runs in one process; start it without torchrun")
    if run.data_dir is not None:
        raise ConfigError("--data-dir: the siamese-reward agent keeps its images in OUT/scnn; leave it out")
    stages = parse_siamese_stages(run.stages, options.oracle_reward)
    with claim_run_folder(run.out, "retrain"):
        return run_siamese_retrain(arch, config, run.out, stages=stages, oracle=options.oracle_reward,
                                   scnn_from=options.scnn_from, resume=run.resume, progress=run.progress)


def evaluator(agent: SiameseAgent, task: TaskSpec, options: SiameseEvalOptions, run: EvalRun) -> SiameseEvaluation:
    from autonav.siamese.evaluate import SiameseEvaluation

    epsilon = 0.0 if run.deterministic else options.epsilon
    return SiameseEvaluation(agent, task, run, epsilon=epsilon)


KIND = register_agent(
    "siamese-reward", summary="ImageNav without localisation: a DQN rewarded by a Siamese CNN's distance to the "
    "goal picture", formats=(FORMAT,), retrain_options=SiameseRetrainOptions, eval_options=SiameseEvalOptions,
    build=build, save=save, load=load, task_spec=task_spec, retrain=retrain, evaluator=evaluator,
    stages=STAGES)

__all__ = ["FORMAT", "KIND", "SiameseEvalOptions", "SiameseRetrainOptions", "build", "evaluator", "load", "retrain",
           "save", "task_spec"]
