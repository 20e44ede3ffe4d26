"""Agent kinds behind `autonav retrain --agent NAME` and `autonav eval`: a registry, and the kinds in it.

Public API:

* :func:`register_agent`, :func:`get_agent_kind`, :func:`agent_kinds`, :func:`kind_of_checkpoint`,
  :class:`AgentKind`, :class:`RetrainRun` -- the registry (:mod:`autonav.agents.registry`);
* :func:`option`, :func:`add_option_flags`, :func:`options_from_args` -- a kind's own flags;
* :class:`EvalRun`, :class:`Evaluation` -- the evaluation contract, re-exported from :mod:`autonav.evaluation`
  (imported on first use: it loads the envs);
* the built-in kinds, which register themselves when this package imports them: ``gru``
  (:mod:`autonav.agents.gru`, PointNav), ``topological`` (:mod:`autonav.agents.topological`, ImageNav),
  ``random-actions`` (:mod:`autonav.agents.random_actions`, the floor and the smallest kind),
  ``siamese-reward`` (:mod:`autonav.agents.siamese_reward`, ImageNav by a DQN on an SCNN's reward) and
  ``dsac`` (:mod:`autonav.agents.dsac`, the target-driven siamese actor-critic on fixed targets).
  A new kind is one more module here that calls :func:`register_agent`, and one more import below.

The task spec every ``agent.pt`` carries is :class:`autonav.envs.task.TaskSpec`. Importing this package is
cheap (no torch): a kind imports its heavy modules when one of its functions runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.agents.registry import (
    AgentKind,
    RetrainRun,
    UnknownAgentError,
    add_option_flags,
    agent_kinds,
    get_agent_kind,
    kind_of_checkpoint,
    option,
    options_from_args,
    register_agent,
)
from autonav.agents import gru, topological, random_actions, siamese_reward, dsac  # noqa: F401  (each registers; gru first)
from autonav.utils.lazy import lazy_getattr

if TYPE_CHECKING:
    from autonav.evaluation import EvalRun, Evaluation

_EXPORTS = {"EvalRun": "autonav.evaluation", "Evaluation": "autonav.evaluation"}

__all__ = sorted(["AgentKind", "RetrainRun", "UnknownAgentError", "add_option_flags", "agent_kinds", "get_agent_kind",
                  "kind_of_checkpoint", "option", "options_from_args", "register_agent", *_EXPORTS])

__getattr__ = lazy_getattr(__name__, _EXPORTS)
