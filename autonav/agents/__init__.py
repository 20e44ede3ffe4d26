"""Agent kinds behind `autonav retrain --agent NAME` and `autonav eval`: a registry, and the task spec
every ``agent.pt`` carries.

Public API:

* :func:`register_agent`, :func:`get_agent_kind`, :func:`agent_kinds`, :func:`kind_of_checkpoint`,
  :class:`AgentKind` -- the registry (:mod:`autonav.agents.registry`);
* :func:`option`, :func:`add_option_flags`, :func:`options_from_args` -- a kind's own flags;
* :class:`TaskSpec` -- what `autonav eval` needs to rebuild an agent's env and episodes
  (:mod:`autonav.agents.task`);
* the built-in kinds: ``gru`` (:mod:`autonav.agents.gru`, PointNav) and ``topological``
  (:mod:`autonav.agents.topological`, ImageNav).

Names are imported on first use: :mod:`autonav.retrain.agent` and :mod:`autonav.topological.checkpoint`
import the task spec without loading the kinds (which import them).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.utils.lazy import lazy_getattr

_EXPORTS = {
    "AgentKind": "autonav.agents.registry",
    "EvalRun": "autonav.agents.registry",
    "Evaluation": "autonav.agents.registry",
    "RetrainRun": "autonav.agents.registry",
    "UnknownAgentError": "autonav.agents.registry",
    "add_option_flags": "autonav.agents.registry",
    "agent_kinds": "autonav.agents.registry",
    "get_agent_kind": "autonav.agents.registry",
    "kind_of_checkpoint": "autonav.agents.registry",
    "option": "autonav.agents.registry",
    "options_from_args": "autonav.agents.registry",
    "register_agent": "autonav.agents.registry",
    "TaskSpec": "autonav.agents.task",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from autonav.agents.registry import (
        AgentKind,
        EvalRun,
        Evaluation,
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
    from autonav.agents.task import TaskSpec


__getattr__ = lazy_getattr(__name__, _EXPORTS)
