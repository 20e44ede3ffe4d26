"""Imitation learning of the navigation module on multi-goal demonstrations (supplement §5.2).

The perception is frozen, so F_vis features and F_CNN embeddings of every demonstration frame and goal
picture are computed once (:func:`encode_multigoal_demos`). Training then plays ``lanes`` demonstrations
side by side, ``chunk_len`` steps per update (truncated BPTT), and builds each lane's graph memory online
with the same :class:`GraphMemory` rule as in rollouts: the memory of a demonstration persists across its
goals, and both the memory and the GRU state carry over from chunk to chunk, resetting only when a lane
starts its next demonstration. The loss is cross-entropy to the expert's action (STOP included).

The order of demonstrations is a fixed function of ``(seed, epoch)``; together with the lanes' positions,
memories and GRU states in the checkpoint (kind ``topological-il``, written by
:class:`autonav.utils.training.TrainingLoop` with its own state), a resumed run is the same as an
uninterrupted one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from autonav.errors import CheckpointError
from autonav.policy import NO_ACTION
from autonav.topological.agent import TopologicalAgent
from autonav.topological.config import ImitationConfig
from autonav.topological.demos import MultiGoalDemoSet
from autonav.topological.memory import GraphMemory, MemorySnapshot
from autonav.utils.training import TrainingLoop

CHECKPOINT = "checkpoint.pt"
KIND = "topological-il"
_MEMORY_FIELDS = ("embeddings", "adjacency", "visit_time", "valid", "current", "time")


@dataclass
class EncodedDemo:
    """One demonstration as the frozen perception sees it."""

    features: Tensor  # [T, D] F_vis of each frame
    embeddings: Tensor  # [T, d] F_CNN of each frame ([T, 0] without memory)
    goal_features: Tensor  # [G, D]
    goal_embeddings: Tensor  # [G, d]
    goal_index: Tensor  # [T] long
    actions: Tensor  # [T] long, the expert's labels
    executed: Tensor  # [T] long, the actions taken (the next step's previous action)

    def __len__(self) -> int:
        return int(self.actions.shape[0])


@torch.no_grad()
def encode_multigoal_demos(agent: TopologicalAgent, demos: MultiGoalDemoSet, batch: int = 256) -> list[EncodedDemo]:
    """Frozen F_vis / F_CNN outputs of every frame and goal picture of ``demos``."""
    agent.eval()
    out = []
    device = agent.policy.actor.weight.device
    for demo in demos:
        frames, goals = demo.frames.to(device), demo.goal_frames.to(device)
        feats = torch.cat([agent.visual_features(frames[i:i + batch]) for i in range(0, len(frames), batch)])
        embs = torch.cat([agent.embeddings(frames[i:i + batch]) for i in range(0, len(frames), batch)])
        out.append(EncodedDemo(feats, embs, agent.visual_features(goals), agent.embeddings(goals),
                               demo.goal_index.long().clone(), demo.actions.long().clone(),
                               demo.executed.long().clone()))
    return out


@dataclass
class ImitationResult:
    iterations: int
    loss: float
    accuracy: float
    validations: list[dict[str, Any]] = field(default_factory=list)


class ImitationTrainer:
    """Truncated-BPTT behavioural cloning of ``agent.policy`` with online memories (module docstring).

    ``writer`` gets ``il/loss``, ``il/accuracy`` and the validation's ``val/<metric>``; ``validate`` runs
    every ``validate_every`` updates and at the end of the run.
    """

    def __init__(self, agent: TopologicalAgent, demos: Sequence[EncodedDemo], config: ImitationConfig, seed: int,
                 out_dir: str | Path, writer: Any = None,
                 validate: Callable[[int], dict[str, float]] | None = None, validate_every: int = 0,
                 progress: bool = True) -> None:
        if not demos:
            raise ValueError("ImitationTrainer: no demonstrations")
        self.agent, self.policy = agent, agent.policy
        self.demos = list(demos)
        self.config, self.seed = config, seed
        self.out_dir = Path(out_dir)
        self.writer, self.validate = writer, validate
        lanes = config.lanes
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.loop = TrainingLoop(KIND, self.out_dir / CHECKPOINT, config.iterations, log_every=config.log_every,
                                 checkpoint_every=config.checkpoint_every, validate_every=validate_every,
                                 writer=writer, prefix="il", progress=progress, desc="imitation")
        self.cursor = 0  # position in the endless, epoch-wise shuffled queue of demonstrations
        self.lane_demo = [-1] * lanes
        self.lane_step = [0] * lanes
        self.hidden = self.policy.initial_hidden(lanes)
        self.memory = (GraphMemory(lanes, self.policy.capacity, self.policy.embed_dim, agent.threshold)
                       if agent.use_memory else None)

    @property
    def iteration(self) -> int:
        return self.loop.iteration

    @property
    def validations(self) -> list[dict[str, Any]]:
        return self.loop.validations

    # -- data ------------------------------------------------------------------------------------------
    def _queue(self, position: int) -> int:
        """Demonstration at ``position`` of the queue: epoch ``e`` is a permutation drawn from ``(seed, e)``."""
        n = len(self.demos)
        epoch, k = divmod(position, n)
        return int(np.random.default_rng([self.seed, 11, epoch]).permutation(n)[k])

    def _next_step(self, lane: int) -> tuple[int, int, bool]:
        """``(demo, step, starts)`` of ``lane``'s next frame, moving on to a new demonstration at the end."""
        demo = self.lane_demo[lane]
        starts = demo < 0 or self.lane_step[lane] >= len(self.demos[demo])
        if starts:
            demo = self._queue(self.cursor)
            self.cursor += 1
            self.lane_demo[lane], self.lane_step[lane] = demo, 0
        step = self.lane_step[lane]
        self.lane_step[lane] += 1
        return demo, step, starts

    def _batch(self) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """``features [T, L, D]``, ``contexts [T, L, G]``, ``masks [T, L]``, ``prev_actions [T, L]`` (the action
        executed before each step, NO_ACTION at a demonstration's start) and ``labels [T, L]`` of one chunk."""
        lanes = self.config.lanes
        feats, contexts, masks, prevs, labels = [], [], [], [], []
        for _ in range(self.config.chunk_len):
            rows = [self._next_step(lane) for lane in range(lanes)]
            demos = [self.demos[d] for d, _, _ in rows]
            s_t = torch.stack([dm.features[t] for dm, (_, t, _) in zip(demos, rows)])
            goal = [int(dm.goal_index[t]) for dm, (_, t, _) in zip(demos, rows)]
            s_goal = torch.stack([dm.goal_features[g] for dm, g in zip(demos, goal)])
            e_goal = torch.stack([dm.goal_embeddings[g] for dm, g in zip(demos, goal)])
            start = torch.tensor([s for _, _, s in rows])
            snapshot = None
            if self.memory is not None:
                e_t = torch.stack([dm.embeddings[t] for dm, (_, t, _) in zip(demos, rows)])
                self.memory.reset(start)
                self.memory.update(e_t, self.agent._similarity)
                snapshot = self.memory.snapshot()
            feats.append(s_t)
            contexts.append(self.policy.pack_context(s_goal, e_goal, snapshot))
            masks.append((~start).float())
            prevs.append(torch.tensor([int(dm.executed[t - 1]) if t > 0 else NO_ACTION
                                       for dm, (_, t, _) in zip(demos, rows)]))
            labels.append(torch.stack([dm.actions[t] for dm, (_, t, _) in zip(demos, rows)]))
        return (torch.stack(feats), torch.stack(contexts), torch.stack(masks), torch.stack(prevs),
                torch.stack(labels))

    # -- training --------------------------------------------------------------------------------------
    def step(self) -> tuple[float, float]:
        """One update on the next chunk; returns (loss, accuracy)."""
        features, contexts, masks, prev, labels = self._batch()
        self.policy.train()
        out = self.policy.forward_sequence(features, contexts, prev, self.hidden, masks)
        logits = out.logits.reshape(-1, out.logits.shape[-1])
        loss = F.cross_entropy(logits, labels.reshape(-1))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.policy.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.hidden = out.hidden.detach()
        accuracy = float((logits.argmax(-1) == labels.reshape(-1)).float().mean())
        return float(loss.detach()), accuracy

    def run(self, resume: bool = True) -> ImitationResult:
        """Train up to ``config.iterations`` updates (continuing from the checkpoint with ``resume``)."""
        if resume:
            self.loop.resume(self._restore)
        self.loop.run(self._update, self._state, self.validate)
        last = self.loop.last
        return ImitationResult(self.iteration, last.get("loss", float("nan")), last.get("accuracy", float("nan")),
                               self.validations)

    def _update(self) -> dict[str, float]:
        loss, accuracy = self.step()  # looked up per call: a test may replace ``step``
        return {"loss": loss, "accuracy": accuracy}

    # -- checkpoints (the loop adds its kind, iteration, log window and validations) -------------------
    def _state(self) -> dict[str, Any]:
        memory = None
        if self.memory is not None:
            memory = {name: getattr(self.memory, name) for name in _MEMORY_FIELDS}
        return {"cursor": self.cursor, "lane_demo": list(self.lane_demo), "lane_step": list(self.lane_step),
                "hidden": self.hidden, "memory": memory, "policy": self.policy.state_dict(),
                "optimizer": self.optimizer.state_dict(), "demos": len(self.demos), "seed": self.seed}

    def _restore(self, state: dict[str, Any]) -> None:
        path = self.loop.path
        if state.get("demos") != len(self.demos) or state.get("seed") != self.seed:
            raise CheckpointError(f"{path}: made with {state.get('demos')} demonstrations and seed "
                                  f"{state.get('seed')}, not {len(self.demos)} and {self.seed}; use another --out")
        try:
            self.policy.load_state_dict(state["policy"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as err:
            raise CheckpointError(f"{path}: does not match this policy ({str(err).splitlines()[0]})") from None
        self.cursor = int(state["cursor"])
        self.lane_demo, self.lane_step = list(state["lane_demo"]), list(state["lane_step"])
        self.hidden = state["hidden"]
        if self.memory is not None and state["memory"] is not None:
            self.memory = GraphMemory.from_snapshot(MemorySnapshot(**state["memory"]), self.agent.threshold)


__all__ = ["EncodedDemo", "ImitationResult", "ImitationTrainer", "encode_multigoal_demos"]
