"""The topological agent on disk: ``agent.pt`` of ``autonav retrain --agent topological``.

One atomic ``torch.save`` of plain data and tensors (``torch.load(..., weights_only=True)`` reads it)::

    format, format_version   "autonav-topological-agent", 1
    vis_architecture         architecture JSON document of F_vis (the plugged-in encoder)
    loc_architecture         architecture JSON document of F_CNN's backbone (None for the memory-less agent)
    feature_dim              F_vis's feature width D (also F_CNN's backbone width)
    embed_dim, loc_hidden    the localisation embedding width d and F_Loc's hidden width
    capacity, num_actions    memory slots N and the action count (4: ImageNav with STOP)
    threshold                epsilon of TM-Eq. 1
    navigation               the NavigationConfig fields
    vis, loc, policy         state dicts
    stage                    "il", "dagger" or "ppo"
    config                   the resolved search config (its ``topological`` section drives eval)
    provenance               free-form plain data

Loading rebuilds every module from the architectures and checks each state dict against it, so weights
that belong to another architecture are a one-line :class:`~autonav.errors.CheckpointError`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autonav.errors import AutonavError, CheckpointError
from autonav.retrain.agent import check_weights
from autonav.search_space import Architecture, architecture_from_dict, architecture_to_dict, build_encoder
from autonav.topological.agent import TopologicalAgent
from autonav.topological.localization import LocalizationNet
from autonav.topological.navigation import NavigationConfig, TopologicalPolicy
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

FORMAT = "autonav-topological-agent"
FORMAT_VERSION = 1


@dataclass
class TopologicalCheckpoint:
    """A loaded (or to-be-saved) topological agent with what it was built from."""

    agent: TopologicalAgent
    vis_arch: Architecture
    loc_arch: Architecture | None
    feature_dim: int
    stage: str
    config: dict[str, Any]
    provenance: dict[str, Any] = field(default_factory=dict)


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
        localization = LocalizationNet(build_encoder(loc_arch, feature_dim), feature_dim, embed_dim, loc_hidden)
    policy = TopologicalPolicy(feature_dim, embed_dim if use_memory else 0, capacity, num_actions, navigation)
    return TopologicalAgent(build_encoder(vis_arch, feature_dim), localization, policy, threshold)


def save_topological_agent(path: str | Path, ckpt: TopologicalCheckpoint) -> None:
    """Write ``ckpt`` atomically (format: module docstring)."""
    agent = ckpt.agent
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
        "stage": ckpt.stage, "config": ckpt.config, "provenance": ckpt.provenance,
    })


def is_topological_checkpoint(state: dict[str, Any]) -> bool:
    return state.get("format") == FORMAT


def load_topological_agent(path: str | Path, state: dict[str, Any] | None = None) -> TopologicalCheckpoint:
    """Rebuild the agent saved at ``path`` (frozen perception, eval mode); one-line errors on any mismatch."""
    where = str(path)
    state = state if state is not None else load_checkpoint(path)
    if not is_topological_checkpoint(state):
        raise CheckpointError(f"{where}: not a topological agent (format={state.get('format')!r})")
    if state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{where}: format_version {state.get('format_version')!r}, expected {FORMAT_VERSION}")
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
    agent.encoder.requires_grad_(False)
    agent.eval()
    return TopologicalCheckpoint(agent=agent, vis_arch=vis_arch, loc_arch=loc_arch,
                                 feature_dim=int(state["feature_dim"]), stage=str(state["stage"]),
                                 config=dict(state["config"]), provenance=dict(state.get("provenance") or {}))


__all__ = ["FORMAT", "TopologicalCheckpoint", "build_agent", "is_topological_checkpoint", "load_topological_agent",
           "save_topological_agent"]
