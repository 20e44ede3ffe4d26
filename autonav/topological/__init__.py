"""The topological-memory agent for image-goal navigation, with any architecture JSON as its visual encoder.

Seeds: topological-memory-navigation (§3: memory module, GCN encoder, attention decoder, recurrent actor)
and the visual-graph-memory supplement (§2, §5: the goal-queried decoder, node limits, contrastive
localisation, multi-goal demonstrations). Modules, each with one job:

* :mod:`~autonav.topological.memory` - the online graph memory (TM-Eq. 1), batched fixed-size tensors;
* :mod:`~autonav.topological.localization` - F_CNN + F_Loc and their losses; :mod:`.pairs` samples
  triplets from the simulator and :mod:`.loc_train` trains and scores the network;
* :mod:`~autonav.topological.navigation` - the navigation module (TM-Eq. 2-6) with the PPO policy interface;
* :mod:`~autonav.topological.agent` - F_vis + memory + policy on raw observations (the rollout hooks);
* :mod:`~autonav.topological.demos` and :mod:`.imitation` - multi-goal demonstrations and imitation;
  :mod:`.dagger` - DAgger rounds on the agent's own multi-goal rollouts, labelled by the expert;
* :mod:`~autonav.topological.stages` - `autonav retrain --agent topological`; :mod:`.evaluate`,
  :mod:`.viz` and :mod:`.cli` - `autonav eval` for this agent, node statistics and graph pictures.

Names are imported on first use (the experiment config embeds :class:`TopologicalConfig`, and the stages
import the experiment config).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.utils.lazy import lazy_getattr

_EXPORTS = {
    "MemoryConfig": "autonav.topological.memory",
    "GraphMemory": "autonav.topological.memory",
    "MemorySnapshot": "autonav.topological.memory",
    "normalized_adjacency": "autonav.topological.memory",
    "NavigationConfig": "autonav.topological.navigation",
    "TopologicalPolicy": "autonav.topological.navigation",
    "LocalizationNet": "autonav.topological.localization",
    "TopologicalAgent": "autonav.topological.agent",
    "TopologicalConfig": "autonav.topological.config",
    "load_topological_agent": "autonav.topological.checkpoint",
    "save_topological_agent": "autonav.topological.checkpoint",
    "evaluate_topological": "autonav.topological.evaluate",
    "run_topological_retrain": "autonav.topological.stages",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from autonav.topological.agent import TopologicalAgent
    from autonav.topological.checkpoint import load_topological_agent, save_topological_agent
    from autonav.topological.config import TopologicalConfig
    from autonav.topological.evaluate import evaluate_topological
    from autonav.topological.localization import LocalizationNet
    from autonav.topological.memory import GraphMemory, MemoryConfig, MemorySnapshot, normalized_adjacency
    from autonav.topological.navigation import NavigationConfig, TopologicalPolicy
    from autonav.topological.stages import run_topological_retrain

__getattr__ = lazy_getattr(__name__, _EXPORTS)
