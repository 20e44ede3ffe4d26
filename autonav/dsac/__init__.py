"""The target-driven deep siamese actor-critic (seed ``imitating-shortest-paths-dsac``, after Zhu et al. 2017):
one network for a few fixed scenes and targets, trained by DAgger on the shortest-path expert (optionally
with the seed's symmetry) or by synchronous A2C. Modules, each with one job:

* :mod:`~autonav.dsac.config` - the ``dsac:`` section of an experiment YAML (no torch);
* :mod:`~autonav.dsac.targets` - fixed targets, their goal pictures and episodes, new targets k steps away,
  the expert's reference path length (geometry only);
* :mod:`~autonav.dsac.model` - siamese trunk, fusion layer, scene-specific feed-forward or LSTM heads;
* :mod:`~autonav.dsac.symmetry` - the observation/target swap and the inverse-action labels;
* :mod:`~autonav.dsac.rollout` - the run's envs and the lockstep episode loop (DAgger's rollouts, validation);
* :mod:`~autonav.dsac.dagger` and :mod:`.a2c` - the trainers; :mod:`.evaluate` - Success, SPL, path length;
* :mod:`~autonav.dsac.agent` - the agent and its ``agent.pt``; :mod:`.stages` - `autonav retrain --agent dsac`.

Names are imported on first use (the experiment config embeds :class:`DSACConfig`, and the stages import the
experiment config).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.utils.lazy import lazy_getattr

_EXPORTS = {
    "DSACConfig": "autonav.dsac.config",
    "Target": "autonav.dsac.targets",
    "SiameseActorCritic": "autonav.dsac.model",
    "symmetric_swap": "autonav.dsac.symmetry",
    "DSACAgent": "autonav.dsac.agent",
    "load_dsac_agent": "autonav.dsac.agent",
    "save_dsac_agent": "autonav.dsac.agent",
    "evaluate_dsac": "autonav.dsac.evaluate",
    "run_dsac_retrain": "autonav.dsac.stages",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from autonav.dsac.agent import DSACAgent, load_dsac_agent, save_dsac_agent
    from autonav.dsac.config import DSACConfig
    from autonav.dsac.evaluate import evaluate_dsac
    from autonav.dsac.model import SiameseActorCritic
    from autonav.dsac.stages import run_dsac_retrain
    from autonav.dsac.symmetry import symmetric_swap
    from autonav.dsac.targets import Target

__getattr__ = lazy_getattr(__name__, _EXPORTS)
