"""Stage 3 of Auto-Navigator (seed §3.1): retrain one fixed architecture auxiliary -> BC -> PPO, and score it.

Public API:

* :class:`RetrainConfig` -- the ``retrain:`` section of an experiment YAML (``bc``, ``ppo``, ``validation``);
* :func:`run_retrain` / :func:`parse_stages` -- the `autonav retrain` pipeline, resumable stage by stage;
* :class:`BCTrainer`, :func:`encode_demonstrations` -- behavioural cloning on a frozen encoder's features;
* :class:`TrainedAgent`, :func:`save_agent`, :func:`load_agent`, :class:`AgentPolicy` -- ``agent.pt``;
* :func:`evaluate_agent`, :func:`summarize`, :func:`plot_spl_vs_distance` -- what `autonav eval` uses.

Names are imported on first use, so ``autonav.experiment`` can import the config without loading the
trainers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.utils.lazy import lazy_getattr

_EXPORTS = {
    "STAGES": "autonav.retrain.config",
    "RetrainBCConfig": "autonav.retrain.config",
    "RetrainConfig": "autonav.retrain.config",
    "RetrainPPOConfig": "autonav.retrain.config",
    "ValidationConfig": "autonav.retrain.config",
    "AgentPolicy": "autonav.retrain.agent",
    "BlindEncoder": "autonav.retrain.agent",
    "TrainedAgent": "autonav.retrain.agent",
    "load_agent": "autonav.retrain.agent",
    "save_agent": "autonav.retrain.agent",
    "BCResult": "autonav.retrain.bc",
    "BCTrainer": "autonav.retrain.bc",
    "encode_demonstrations": "autonav.retrain.bc",
    "evaluate_agent": "autonav.retrain.evaluate",
    "make_episodes": "autonav.retrain.evaluate",
    "summarize": "autonav.retrain.evaluate",
    "task_config": "autonav.retrain.evaluate",
    "plot_spl_vs_distance": "autonav.retrain.plots",
    "save_trajectory_maps": "autonav.retrain.plots",
    "RetrainOutcome": "autonav.retrain.stages",
    "parse_stages": "autonav.retrain.stages",
    "run_retrain": "autonav.retrain.stages",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from autonav.retrain.agent import (
        AgentPolicy,
        BlindEncoder,
        TrainedAgent,
        load_agent,
        save_agent,
    )
    from autonav.retrain.bc import BCResult, BCTrainer, encode_demonstrations
    from autonav.retrain.config import (
        STAGES,
        RetrainBCConfig,
        RetrainConfig,
        RetrainPPOConfig,
        ValidationConfig,
    )
    from autonav.retrain.evaluate import (
        evaluate_agent,
        make_episodes,
        summarize,
        task_config,
    )
    from autonav.retrain.plots import plot_spl_vs_distance, save_trajectory_maps
    from autonav.retrain.stages import RetrainOutcome, parse_stages, run_retrain


__getattr__ = lazy_getattr(__name__, _EXPORTS)
