"""The siamese-reward agent's ``agent.pt``: the trained Q-network, the SCNN that rewarded it, the task.

Format ``autonav-siamese-reward-v1`` (written with :func:`autonav.utils.checkpoint.save_checkpoint`, read
with ``weights_only=True``)::

    format        "autonav-siamese-reward-v1"
    task          the TaskSpec (ImageNav, three actions, success radius, step limit, sensors)
    q_spec        what rebuilds the Q-network (autonav.siamese.networks.q_spec)
    q_state       its weights, SB3's ``model.q_net.state_dict()``
    reward        the reward settings it was trained with (mode, threshold, max_reward, success_reward)
    scnn_spec     the SCNN's spec (None for an oracle-reward agent)
    scnn_state    the SCNN's weights (None for an oracle-reward agent)
    epsilon       epsilon of its epsilon-greedy actions in evaluation (0: argmax)
    stage, seed, provenance

Acting needs only the Q-network: :class:`QPolicy` (an :data:`autonav.evaluation.Policy`, picklable, so
evaluation workers can hold it) packs the env observation as the DQN saw it
(:func:`autonav.siamese.reward.pack_observation`) and takes the argmax, or with probability epsilon a
uniformly random action drawn from a per-episode generator seeded by ``(seed, episode id)``.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.errors import CheckpointError
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

FORMAT = "autonav-siamese-reward-v1"
_KEYS = ("task", "q_spec", "q_state", "reward", "epsilon")


@dataclass
class SiameseAgent:
    """The contents of ``agent.pt`` (module docstring)."""

    task: dict[str, Any]
    q_spec: dict[str, Any]
    q_state: dict[str, torch.Tensor]
    reward: dict[str, Any]
    scnn_spec: dict[str, Any] | None = None
    scnn_state: dict[str, torch.Tensor] | None = None
    epsilon: float = 0.05
    stage: str = "dqn"
    seed: int = 0
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def inputs(self) -> str:
        """``rgb`` or ``rgbd``: what the Q-network reads of the view and of the goal picture."""
        return "rgbd" if int(self.q_spec["in_channels"]) == 4 else "rgb"

    def policy(self, epsilon: float | None = None, seed: int = 0) -> QPolicy:
        """The agent acting with ``epsilon`` (default: its own) and actions drawn from ``seed``."""
        return QPolicy(self.q_spec, self.q_state, self.epsilon if epsilon is None else epsilon,
                       self.seed * 1_000_003 + seed)


class QPolicy:
    """Epsilon-greedy on the trained Q-values (module docstring); builds its network on first use."""

    def __init__(self, spec: Mapping[str, Any], state: Mapping[str, torch.Tensor], epsilon: float, seed: int) -> None:
        self.spec, self.state, self.epsilon, self.seed = dict(spec), dict(state), float(epsilon), int(seed)
        self._net: torch.nn.Module | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_net": None}

    def q_values(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """Q-values ``[A]`` of one env observation."""
        from autonav.siamese.networks import build_q_values
        from autonav.siamese.reward import pack_observation

        if self._net is None:
            self._net = build_q_values(self.spec, self.state, "agent.pt")
        inputs = "rgbd" if int(self.spec["in_channels"]) == 4 else "rgb"
        with torch.no_grad():
            return self._net(torch.as_tensor(pack_observation(dict(obs), inputs))[None])[0]

    def __call__(self, obs: Mapping[str, Any], state: Any) -> int:
        if "rng" not in state.memory:
            state.memory["rng"] = np.random.default_rng([self.seed, zlib.crc32(state.episode.episode_id.encode())])
        rng = state.memory["rng"]
        if self.epsilon > 0.0 and rng.random() < self.epsilon:
            return int(rng.integers(int(self.spec["num_actions"])))
        return int(torch.argmax(self.q_values(obs)))


def save_siamese_agent(path: str | Path, agent: SiameseAgent) -> None:
    """Write ``agent.pt`` atomically."""
    save_checkpoint(path, {"format": FORMAT, "task": agent.task, "q_spec": agent.q_spec, "q_state": agent.q_state,
                           "reward": agent.reward, "scnn_spec": agent.scnn_spec, "scnn_state": agent.scnn_state,
                           "epsilon": float(agent.epsilon), "stage": agent.stage, "seed": int(agent.seed),
                           "provenance": agent.provenance})


def load_siamese_agent(path: str | Path, state: Mapping[str, Any] | None = None) -> SiameseAgent:
    """Read ``agent.pt`` (``state``: the already-loaded file); a foreign or incomplete file is one line, and
    the Q-network's weights are checked against its spec here, not at the first step of an evaluation."""
    from autonav.siamese.networks import build_q_values

    state = dict(state) if state is not None else load_checkpoint(path)
    if state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a siamese-reward agent (format {state.get('format')!r})")
    missing = [k for k in _KEYS if k not in state]
    if missing:
        raise CheckpointError(f"{path}: siamese-reward agent without {', '.join(missing)}")
    agent = SiameseAgent(task=dict(state["task"]), q_spec=dict(state["q_spec"]), q_state=dict(state["q_state"]),
                         reward=dict(state["reward"]), scnn_spec=state.get("scnn_spec"),
                         scnn_state=state.get("scnn_state"), epsilon=float(state["epsilon"]),
                         stage=str(state.get("stage", "dqn")), seed=int(state.get("seed", 0)),
                         provenance=dict(state.get("provenance") or {}))
    build_q_values(agent.q_spec, agent.q_state, str(path))
    return agent


__all__ = ["FORMAT", "QPolicy", "SiameseAgent", "load_siamese_agent", "save_siamese_agent"]
