"""Imitation learning of the navigation module on multi-goal demonstrations (supplement §5.2).

The perception is frozen, so F_vis features and F_CNN embeddings of every demonstration frame and goal
picture are computed once (:func:`encode_multigoal_demos`). Training then plays ``lanes`` demonstrations
side by side, ``chunk_len`` steps per update (truncated BPTT), and builds each lane's graph memory online
with the same :class:`GraphMemory` rule as in rollouts: the memory of a demonstration persists across its
goals, and both the memory and the GRU state carry over from chunk to chunk, resetting only when a lane
starts its next demonstration. The loss is cross-entropy to the expert's action (STOP included).

The order of demonstrations is a fixed function of ``(seed, epoch)``; together with the lanes' positions,
memories and GRU states in the checkpoint, a resumed run is the same as an uninterrupted one.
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
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

CHECKPOINT = "checkpoint.pt"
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
    """Truncated-BPTT behavioural cloning of ``agent.policy`` with online memories (module docstring)."""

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
        self.writer, self.validate, self.validate_every = writer, validate, validate_every
        self.progress = progress
        lanes = config.lanes
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.iteration = 0
        self.cursor = 0  # position in the endless, epoch-wise shuffled queue of demonstrations
        self.lane_demo = [-1] * lanes
        self.lane_step = [0] * lanes
        self.hidden = self.policy.initial_hidden(lanes)
        self.memory = (GraphMemory(lanes, self.policy.capacity, self.policy.embed_dim, agent.threshold)
                       if agent.use_memory else None)
        self.validations: list[dict[str, Any]] = []
        self._window: list[tuple[float, float]] = []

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
        path = self.out_dir / CHECKPOINT
        if resume and path.is_file():
            self._restore(path)
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.config.iterations, initial=self.iteration, desc="imitation", unit="it")
        loss = accuracy = float("nan")
        try:
            while self.iteration < self.config.iterations:
                loss, accuracy = self.step()
                self.iteration += 1
                self._window.append((loss, accuracy))
                if self.iteration % self.config.log_every == 0 and self.writer is not None:
                    window = np.asarray(self._window[-self.config.log_every:])
                    self.writer.add_scalar("il/loss", float(window[:, 0].mean()), self.iteration)
                    self.writer.add_scalar("il/accuracy", float(window[:, 1].mean()), self.iteration)
                last = self.iteration == self.config.iterations
                if self.validate is not None and self.validate_every and (
                        self.iteration % self.validate_every == 0 or last):
                    summary = self.validate(self.iteration)
                    self.validations.append({"iteration": self.iteration, **summary})
                    if self.writer is not None:
                        for name, value in summary.items():
                            self.writer.add_scalar(f"val/{name}", value, self.iteration)
                if self.iteration % self.config.checkpoint_every == 0 or last:
                    self._save(path)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.3f}", acc=f"{accuracy:.2f}")
        finally:
            if bar is not None:
                bar.close()
        window = np.asarray(self._window[-self.config.log_every:]) if self._window else np.full((1, 2), np.nan)
        return ImitationResult(self.iteration, float(window[:, 0].mean()), float(window[:, 1].mean()),
                               self.validations)

    # -- checkpoints -----------------------------------------------------------------------------------
    def _save(self, path: Path) -> None:
        memory = None
        if self.memory is not None:
            memory = {name: getattr(self.memory, name) for name in _MEMORY_FIELDS}
        save_checkpoint(path, {
            "kind": "topological-il", "iteration": self.iteration, "cursor": self.cursor,
            "lane_demo": list(self.lane_demo), "lane_step": list(self.lane_step), "hidden": self.hidden,
            "memory": memory, "policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
            "window": [list(w) for w in self._window[-self.config.log_every:]], "validations": self.validations,
            "demos": len(self.demos), "seed": self.seed,
        })

    def _restore(self, path: Path) -> None:
        state = load_checkpoint(path)
        if state.get("kind") != "topological-il":
            raise CheckpointError(f"{path}: not an imitation checkpoint (kind={state.get('kind')!r})")
        if state.get("demos") != len(self.demos) or state.get("seed") != self.seed:
            raise CheckpointError(f"{path}: made with {state.get('demos')} demonstrations and seed "
                                  f"{state.get('seed')}, not {len(self.demos)} and {self.seed}; use another --out")
        try:
            self.policy.load_state_dict(state["policy"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as err:
            raise CheckpointError(f"{path}: does not match this policy ({str(err).splitlines()[0]})") from None
        self.iteration, self.cursor = int(state["iteration"]), int(state["cursor"])
        self.lane_demo, self.lane_step = list(state["lane_demo"]), list(state["lane_step"])
        self.hidden = state["hidden"]
        if self.memory is not None and state["memory"] is not None:
            self.memory = GraphMemory.from_snapshot(MemorySnapshot(**state["memory"]), self.agent.threshold)
        self._window = [tuple(w) for w in state["window"]]
        self.validations = list(state["validations"])


__all__ = ["EncodedDemo", "ImitationResult", "ImitationTrainer", "encode_multigoal_demos"]
