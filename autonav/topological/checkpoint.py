"""The topological agent on disk: ``agent.pt`` of ``autonav retrain --agent topological``.

One atomic ``torch.save`` of plain data and tensors (``torch.load(..., weights_only=True)`` reads it)::

    format, format_version   "autonav-topological-agent", 2
    vis_architecture         architecture JSON document of F_vis (the plugged-in encoder)
    loc_architecture         architecture JSON document of F_CNN's backbone (None for the memory-less agent)
    feature_dim              F_vis's feature width D (also F_CNN's backbone width)
    embed_dim, loc_hidden    the localisation embedding width d and F_Loc's hidden width
    capacity, num_actions    memory slots N and the action count (4: ImageNav with STOP)
    threshold                epsilon of TM-Eq. 1
    navigation               the NavigationConfig fields
    vis, loc, policy         state dicts
    goal_head                optional: the goal-reached head's ``hidden_dim`` and ``state``, the STOP rule
                             (``stop``: policy / goal_head) and its ``threshold``; None or absent: no head
    stage                    "il", "dagger" or "ppo"
    config                   the agent's task spec (:class:`~autonav.envs.task.TaskSpec` as plain data: the
                             ImageNav env, step limit, reward, success distance and bands `autonav eval`
                             rebuilds), not the experiment config tree
    provenance               free-form plain data

Loading rebuilds every module from the architectures and checks each state dict against it, so weights
that belong to another architecture are a one-line :class:`~autonav.errors.CheckpointError`.

Format 1 (still read) stored the whole resolved experiment config tree under ``config``; the loader derives
the task spec from its ``sim`` and ``topological.task`` sections alone (:func:`task_from_search_tree`, no
``ExperimentConfig`` is built).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autonav.envs.task import TaskSpec, parse_section, tree_section
from autonav.errors import AutonavError, CheckpointError
from autonav.retrain.agent import check_weights
from autonav.search_space import Architecture, architecture_from_dict, architecture_to_dict, build_encoder
from autonav.topological.agent import TopologicalAgent
from autonav.topological.localization import build_localization_net
from autonav.topological.navigation import NavigationConfig, TopologicalPolicy
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

FORMAT = "autonav-topological-agent"
FORMAT_VERSION = 2
READABLE_VERSIONS: tuple[int, ...] = (1, 2)
"""Format versions :func:`load_topological_agent` reads (1: the config tree instead of the task spec)."""


@dataclass
class TopologicalCheckpoint:
    """A loaded (or to-be-saved) topological agent with what it was built from."""

    agent: TopologicalAgent
    vis_arch: Architecture
    loc_arch: Architecture | None
    feature_dim: int
    stage: str
    config: dict[str, Any]
    """The experiment config tree the retrain passes (loaded: a format-1 file's tree, else {})."""
    provenance: dict[str, Any] = field(default_factory=dict)
    task: TaskSpec | None = None
    """The ImageNav task it is trained for; None: derived from ``config``."""

    def task_spec(self, where: str = "agent") -> TaskSpec:
        """The task spec ``agent.pt`` stores: ``task``, else derived from the ``config`` tree."""
        return self.task if self.task is not None else task_from_search_tree(self.config, where)


def task_from_search_tree(tree: Any, where: str) -> TaskSpec:
    """The agent's ImageNav task from a experiment config tree (a format-1 ``config``, or the retrain's own).

    Reads ``sim`` and ``topological.task`` only, each key with its default; equals
    ``TaskSpec.from_env_config(config.topological.task.env_config(config.sim))`` of the parsed config.
    """
    from autonav.sim.simulator import SimConfig
    from autonav.topological.config import TopologicalTaskConfig

    if not isinstance(tree, Mapping):
        raise CheckpointError(f"{where}: stored config: expected a mapping, got {type(tree).__name__}")
    sim = parse_section(SimConfig, tree_section(tree, "sim", where), "sim", where)
    task = parse_section(TopologicalTaskConfig, tree_section(tree, "topological.task", where), "topological.task",
                         where)
    try:
        return TaskSpec.from_env_config(task.env_config(sim))
    except ValueError as err:
        raise CheckpointError(f"{where}: stored config is invalid (topological.task: {err})") from None


def build_agent(vis_arch: Architecture, loc_arch: Architecture | None, feature_dim: int, embed_dim: int,
                loc_hidden: int, capacity: int, num_actions: int, threshold: float,
                navigation: NavigationConfig) -> TopologicalAgent:
    """A fresh agent: F_vis from ``vis_arch``, F_CNN from ``loc_arch`` (None: memory-less), a new policy."""
    use_memory = navigation.use_memory
    if use_memory and loc_arch is None:
        raise AutonavError("a memory agent needs the localisation network's architecture")
    localization = None
    if use_memory:
        assert loc_arch is not None
        localization = build_localization_net(loc_arch, feature_dim, embed_dim, loc_hidden)
    policy = TopologicalPolicy(feature_dim, embed_dim if use_memory else 0, capacity, num_actions, navigation)
    return TopologicalAgent(build_encoder(vis_arch, feature_dim), localization, policy, threshold)


def save_topological_agent(path: str | Path, ckpt: TopologicalCheckpoint) -> None:
    """Write ``ckpt`` atomically (format: module docstring)."""
    agent = ckpt.agent
    task = ckpt.task_spec(str(path))
    loc = agent.localization
    save_checkpoint(path, {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "vis_architecture": architecture_to_dict(ckpt.vis_arch),
        "loc_architecture": architecture_to_dict(ckpt.loc_arch) if ckpt.loc_arch is not None else None,
        "feature_dim": ckpt.feature_dim,
        "embed_dim": agent.policy.embed_dim,
        "loc_hidden": loc.hidden_dim if loc is not None else 0,
        "capacity": agent.policy.capacity, "num_actions": agent.policy.num_actions,
        "threshold": agent.threshold,
        "navigation": dataclasses.asdict(agent.policy.config),
        "vis": agent.encoder["vis"].state_dict(),
        "loc": loc.state_dict() if loc is not None else None,
        "policy": agent.policy.state_dict(),
        "goal_head": goal_head_state(agent),
        "stage": ckpt.stage, "config": task.to_dict(), "provenance": ckpt.provenance,
    })


def goal_head_state(agent: TopologicalAgent) -> dict[str, Any] | None:
    """``agent.pt``'s optional ``goal_head`` entry: the head's width and weights and the STOP rule (None: no head)."""
    head = agent.goal_head
    if head is None:
        return None
    return {"hidden_dim": int(head.hidden_dim), "state": head.state_dict(), "stop": agent.stop_rule,
            "threshold": float(agent.stop_threshold)}


def load_goal_head(agent: TopologicalAgent, entry: Any, where: str) -> None:
    """Rebuild ``agent.goal_head`` and the STOP rule from :func:`goal_head_state`'s entry (absent: none)."""
    from autonav.topological.goal_head import STOP_RULES, GoalHead

    if entry is None:
        return
    try:
        head = GoalHead(agent.policy.feature_dim, agent.policy.embed_dim, int(entry["hidden_dim"]))
        rule, threshold = str(entry["stop"]), float(entry["threshold"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{where}: goal_head: cannot rebuild the goal-reached head ({err})") from None
    if rule not in STOP_RULES:
        raise CheckpointError(f"{where}: goal_head.stop: expected one of {list(STOP_RULES)}, got {rule!r}")
    check_weights(head, entry.get("state") or {}, "goal-reached head", where)
    agent.goal_head = head.requires_grad_(False).eval()
    agent.stop_rule, agent.stop_threshold = rule, threshold


def is_topological_checkpoint(state: dict[str, Any]) -> bool:
    return state.get("format") == FORMAT


def load_topological_agent(path: str | Path, state: dict[str, Any] | None = None) -> TopologicalCheckpoint:
    """Rebuild the agent saved at ``path`` (frozen perception, eval mode); one-line errors on any mismatch."""
    where = str(path)
    state = state if state is not None else load_checkpoint(path)
    if not is_topological_checkpoint(state):
        raise CheckpointError(f"{where}: not a topological agent (format={state.get('format')!r})")
    version = state.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise CheckpointError(f"{where}: format_version {version!r} is not supported (this autonav reads "
                              f"topological agent format versions {', '.join(map(str, READABLE_VERSIONS))})")
    if "config" not in state:
        raise CheckpointError(f"{where}: config: required field is missing")
    if version >= 2:
        config: dict[str, Any] = {}
        task = TaskSpec.parse(state["config"], where)
    else:  # format 1: the whole experiment config tree; only its task settings are read
        config = dict(state["config"] or {})
        task = task_from_search_tree(config, where)
    if task.task != "imagenav":
        raise CheckpointError(f"{where}: a topological agent's task must be imagenav, got {task.task!r}")
    try:
        vis_arch = architecture_from_dict(state["vis_architecture"])
        loc_arch = architecture_from_dict(state["loc_architecture"]) if state["loc_architecture"] else None
        navigation = NavigationConfig(**state["navigation"])
        agent = build_agent(vis_arch, loc_arch, int(state["feature_dim"]), int(state["embed_dim"]),
                            int(state["loc_hidden"]), int(state["capacity"]), int(state["num_actions"]),
                            float(state["threshold"]), navigation)
    except (KeyError, TypeError, ValueError, AutonavError) as err:
        raise CheckpointError(f"{where}: cannot rebuild the agent ({str(err).splitlines()[0]})") from None
    check_weights(agent.encoder["vis"], state["vis"], f"F_vis ({vis_arch.to_string()})", where)
    if agent.localization is not None:
        check_weights(agent.localization, state["loc"] or {}, "localisation network", where)
    check_weights(agent.policy, state["policy"], "navigation policy", where)
    load_goal_head(agent, state.get("goal_head"), where)
    agent.encoder.requires_grad_(False)
    agent.eval()
    return TopologicalCheckpoint(agent=agent, vis_arch=vis_arch, loc_arch=loc_arch,
                                 feature_dim=int(state["feature_dim"]), stage=str(state["stage"]),
                                 config=config, provenance=dict(state.get("provenance") or {}), task=task)


__all__ = ["FORMAT", "FORMAT_VERSION", "READABLE_VERSIONS", "TopologicalCheckpoint", "build_agent",
           "is_topological_checkpoint", "load_topological_agent", "save_topological_agent", "task_from_search_tree"]
