"""The ``dsac`` agent in memory (:class:`DSACAgent`) and its ``agent.pt``.

``agent.pt`` (format ``autonav-dsac-agent``, version 1) holds, as plain data and tensors::

    format, format_version   "autonav-dsac-agent", 1
    architecture             the trunk's architecture JSON document
    model                    feature_dim, fusion_dim, hidden_dim, head, frozen_trunk, scenes (one head each)
    weights                  the network's state dict
    targets                  the trained targets (scene_id, x, y, yaw in radians), in head order of scenes
    config                   the TaskSpec (autonav.envs.task): what `autonav eval` rebuilds the env from
    temperature, stage, provenance

Loading rebuilds the network from ``architecture`` and ``model`` and loads the weights strictly, so any
mismatch, and a checkpoint of another agent kind, is a one-line :class:`~autonav.errors.CheckpointError`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from autonav.dsac.config import DSACModelConfig
from autonav.dsac.model import SiameseActorCritic
from autonav.dsac.targets import Target, scene_order
from autonav.envs.task import TaskSpec
from autonav.errors import AutonavError, CheckpointError
from autonav.retrain.agent import check_weights
from autonav.search_space import Architecture, architecture_from_dict, architecture_to_dict, build_encoder
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

FORMAT = "autonav-dsac-agent"
FORMAT_VERSION = 1


@dataclass
class DSACAgent:
    """A DSAC network with everything needed to run it again: its trunk architecture, targets and task."""

    model: SiameseActorCritic
    arch: Architecture
    targets: list[Target]
    task: TaskSpec
    feature_dim: int
    fusion_dim: int
    temperature: float = 0.0
    stage: str = "init"
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def scenes(self) -> tuple[str, ...]:
        return self.model.scenes

    def model_record(self) -> dict[str, Any]:
        return {"feature_dim": self.feature_dim, "fusion_dim": self.fusion_dim, "hidden_dim": self.model.hidden_dim,
                "head": self.model.head_kind, "frozen_trunk": self.model.frozen_trunk, "scenes": list(self.scenes)}


def build_model(arch: Architecture, feature_dim: int, scenes: Sequence[str], model: DSACModelConfig,
                seed: int) -> SiameseActorCritic:
    """A fresh network whose weights depend on ``seed`` alone (the global RNG is left as it was)."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        trunk = build_encoder(arch, feature_dim)
        return SiameseActorCritic(trunk, feature_dim, scenes, fusion_dim=model.fusion_dim, hidden_dim=model.hidden_dim,
                                  head=model.head, frozen_trunk=model.trunk == "frozen")


def load_trunk(model: SiameseActorCritic, path: str | Path, arch: Architecture) -> None:
    """Start the trunk from a Stage 1 ``encoder.pt`` of the same architecture (``dsac.model.trunk_from``)."""
    state = load_checkpoint(path)
    if "format" in state or "model" not in state:
        raise CheckpointError(f"{path}: dsac.model.trunk_from: not a Stage 1 encoder checkpoint (format="
                              f"{state.get('format')!r}; expected RUN/aux/encoder.pt of `autonav retrain`)")
    check_weights(model.trunk, state["model"], f"the trunk ({arch.to_string()})", str(path))


def fresh_agent(arch: Architecture, feature_dim: int, targets: Sequence[Target], scenes: Sequence[str],
                model: DSACModelConfig, task: TaskSpec, temperature: float, seed: int) -> DSACAgent:
    """An untrained agent for ``targets`` with one head per scene of ``scenes``."""
    missing = [s for s in scene_order(targets) if s not in scenes]
    if missing:
        raise CheckpointError(f"target scene {missing[0]} has no head (heads: {', '.join(scenes)})")
    net = build_model(arch, feature_dim, scenes, model, seed)
    if model.trunk_from:
        load_trunk(net, model.trunk_from, arch)
    return DSACAgent(net, arch, list(targets), task, feature_dim, model.fusion_dim, temperature)


def save_dsac_agent(path: str | Path, agent: DSACAgent) -> None:
    save_checkpoint(path, {
        "format": FORMAT, "format_version": FORMAT_VERSION, "architecture": architecture_to_dict(agent.arch),
        "model": agent.model_record(), "weights": agent.model.state_dict(),
        "targets": [t.to_dict() for t in agent.targets], "config": agent.task.to_dict(),
        "temperature": float(agent.temperature), "stage": agent.stage, "provenance": dict(agent.provenance)})


def load_dsac_agent(path: str | Path, state: Mapping[str, Any] | None = None) -> DSACAgent:
    """Rebuild the agent saved at ``path``; one-line CheckpointError for another kind's file or any mismatch."""
    where = str(path)
    state = dict(state) if state is not None else load_checkpoint(path)
    if state.get("format") != FORMAT:
        raise CheckpointError(f"{where}: not a dsac agent (format={state.get('format')!r}, expected {FORMAT!r}); "
                              "this checkpoint belongs to another agent kind")
    version = state.get("format_version")
    if isinstance(version, bool) or version != FORMAT_VERSION:
        raise CheckpointError(f"{where}: format_version {version!r} is not supported (this autonav reads dsac "
                              f"agent format version {FORMAT_VERSION})")
    task = TaskSpec.parse(state.get("config"), where)
    try:
        arch = architecture_from_dict(state["architecture"])
        record = state["model"]
        targets = [Target.from_dict(t, f"{where}: targets[{i}]") for i, t in enumerate(state["targets"])]
        model = DSACModelConfig(head=record["head"], trunk="frozen" if record["frozen_trunk"] else "trained",
                                fusion_dim=int(record["fusion_dim"]), hidden_dim=int(record["hidden_dim"]))
        net = SiameseActorCritic(build_encoder(arch, int(record["feature_dim"])), int(record["feature_dim"]),
                                 [str(s) for s in record["scenes"]], fusion_dim=model.fusion_dim,
                                 hidden_dim=model.hidden_dim, head=model.head, frozen_trunk=model.trunk == "frozen")
    except (KeyError, TypeError, ValueError, AutonavError) as err:
        raise CheckpointError(f"{where}: cannot rebuild the dsac agent ({str(err).splitlines()[0]})") from None
    check_weights(net, state["weights"], "dsac network", where)
    net.eval()
    return DSACAgent(net, arch, targets, task, int(record["feature_dim"]), model.fusion_dim,
                     float(state.get("temperature", 0.0)), str(state.get("stage", "init")),
                     dict(state.get("provenance") or {}))


__all__ = ["DSACAgent", "FORMAT", "FORMAT_VERSION", "build_model", "fresh_agent", "load_dsac_agent", "load_trunk",
           "save_dsac_agent"]
