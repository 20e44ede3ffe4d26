"""Stage 2 of the retrain: behavioural cloning of the GRU policy on a fixed, frozen encoder.

The encoder does not learn in this stage (seed §3.1: "pre-training the policy module π with fixed f"),
so its feature of every demonstration frame is computed exactly once (:func:`encode_demonstrations`)
and the policy trains on ``Demonstration(observation=features, ...)``: an update costs a GRU pass, not
a CNN pass, and the frames can be dropped from memory. Training walks the demonstrations in truncated-
BPTT chunks with the hidden state carried from chunk to chunk of the same lanes
(:class:`autonav.policy.chunks.ChunkStream`, the same walk the search's policy step uses), with the
expert's soft labels as targets (:func:`autonav.policy.bc_loss`).

The loop is :class:`autonav.utils.training.TrainingLoop`; its checkpoint (kind ``retrain-bc``) holds the
policy, Adam, the stream position and carried state besides the loop's own (iteration, log window,
validations), so a resumed run ends at exactly the weights of an uninterrupted one.

**Data parallel** (under ``torchrun``, :mod:`autonav.utils.distributed`): every rank walks the same stream,
builds the same ``(T, N)`` batch and keeps its ``N/W`` lanes (``retrain.bc.lanes`` must divide by W). Its
loss is scaled by W x (its weighted valid steps) / (the batch's), so the mean of the rank gradients, one
all-reduce before the clip, is the full batch's gradient; the lanes' new hidden states are summed over the
ranks so every rank carries (and rank 0 checkpoints) the whole batch's. Rank 0 alone writes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from autonav.errors import CheckpointError
from autonav.policy import (
    NO_ACTION,
    BlockedWeights,
    Demonstration,
    RecurrentPolicy,
    bc_accuracy,
    bc_loss,
    encode_pointgoal,
    inflection_coefficient,
    inflection_weights,
)
from autonav.policy.bc import SequenceBatch
from autonav.policy.chunks import ChunkStream
from autonav.policy.demos import DemoSet
from autonav.retrain.agent import check_weights
from autonav.retrain.config import RetrainBCConfig
from autonav.utils.distributed import (
    all_reduce_gradients,
    all_reduce_sum,
    broadcast_module,
    check_divisible,
    context,
    shard_indices,
)
from autonav.utils.training import TrainingLoop

CHECKPOINT = "checkpoint.pt"
KIND = "retrain-bc"
_STREAM_SALT = 17
Validator = Callable[[int], dict[str, Any]]
"""``validate(iteration) -> summary``: called every ``validate_every`` updates and at the end of the run
(the :mod:`autonav.utils.training` rule)."""


@torch.no_grad()
def encode_demonstrations(encoder: nn.Module, demos: DemoSet, batch_size: int = 256) -> DemoSet:
    """The same demonstrations with each frame replaced by the frozen encoder's feature ``[L, D]`` float32.

    ``encoder`` is what the policy will look through (e.g. a :class:`~autonav.retrain.agent.BlindEncoder`);
    it runs in eval mode and its mode is restored afterwards. Frames are ``[L, H, W, C]`` in the
    :func:`autonav.policy.observations_to_image` convention (``load_demonstrations`` stores them so).
    """
    was_training = encoder.training
    encoder.eval()
    out: list[Demonstration] = []
    try:
        for demo in demos.demos:
            frames = np.asarray(demo.observation)
            parts = []
            for lo in range(0, len(frames), batch_size):
                x = torch.from_numpy(np.ascontiguousarray(frames[lo : lo + batch_size])).float()
                parts.append(encoder(x.permute(0, 3, 1, 2).contiguous()).feature.float())
            features = torch.cat(parts).numpy()
            out.append(Demonstration(observation=features, goal=demo.goal, action=demo.action, label=demo.label))
    finally:
        encoder.train(was_training)
    return DemoSet(out, demos.scenes)


@dataclass
class BCResult:
    """What the BC stage produced."""

    policy: RecurrentPolicy
    iterations: int
    loss: float
    """Mean BC loss over the last ``log_every`` updates."""
    accuracy: float
    validations: list[dict[str, Any]] = field(default_factory=list)
    """One entry per validation: ``iteration`` and the summary means."""


class BCTrainer:
    """Behavioural cloning of ``policy`` on precomputed features (module docstring).

    ``writer`` (a TensorBoard ``SummaryWriter``) gets ``bc/loss``, ``bc/accuracy`` and the validation's
    ``val/<metric>``; ``validate`` runs every ``validate_every`` updates and at the end of the run.
    """

    def __init__(
        self, policy: RecurrentPolicy, demos: DemoSet, config: RetrainBCConfig, seed: int, out_dir: str | Path,
        writer: Any | None = None, validate: Validator | None = None, validate_every: int = 0,
        progress: bool = True,
    ) -> None:
        first = np.asarray(demos.demos[0].observation)
        if first.ndim != 2 or first.shape[1] != policy.feature_dim:
            raise ValueError(f"BCTrainer: expected precomputed features [L, {policy.feature_dim}], got {first.shape}"
                             " (run encode_demonstrations first)")
        self.dist = context()
        check_divisible("retrain.bc.lanes", config.lanes, self.dist.world_size)
        self.policy, self.config, self.seed = policy, config, seed
        self.out_dir = Path(out_dir)
        self.writer, self.validate = writer, validate
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr, betas=config.betas,
                                          weight_decay=config.weight_decay)
        self.stream = ChunkStream(demos, config.chunk_len, config.lanes, policy.hidden_size, seed, _STREAM_SALT)
        self.inflection_coefficient = inflection_coefficient(demos.demos) if config.inflection_weighting else None
        self.blocked = BlockedWeights(demos.demos, config.blocked_weight) if config.blocked_weight != 1.0 else None
        self.loop = TrainingLoop(KIND, self.out_dir / CHECKPOINT, config.iterations, log_every=config.log_every,
                                 checkpoint_every=config.checkpoint_every, validate_every=validate_every,
                                 writer=writer, prefix="bc", progress=progress, desc="retrain bc",
                                 main=self.dist.main)

    @property
    def iteration(self) -> int:
        return self.loop.iteration

    @iteration.setter
    def iteration(self, value: int) -> None:
        self.loop.iteration = value

    @property
    def validations(self) -> list[dict[str, Any]]:
        return self.loop.validations

    @property
    def checkpoint_path(self) -> Path:
        return self.loop.path

    def step(self) -> tuple[float, float]:
        """One update on the next (T, N) chunk batch; the carried hidden state is detached."""
        if self.config.lr_decay == "linear":  # a function of the iteration alone, so a resumed run is exact
            for group in self.optimizer.param_groups:
                group["lr"] = self.config.lr * (1.0 - self.iteration / self.config.iterations)
        batch, hidden = self.stream.next()
        t, n = batch.action.shape
        prev_action = batch.prev_action
        if self.config.prev_action_dropout > 0:
            # a pure function of (seed, iteration), so a resumed run drops exactly the same inputs
            gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.iteration)
            drop = torch.rand(prev_action.shape, generator=gen) < self.config.prev_action_dropout
            prev_action = torch.where(drop, torch.full_like(prev_action, NO_ACTION), prev_action)
        weight = None
        if self.inflection_coefficient is not None:  # the taken previous action, not the dropped-out input
            weight = inflection_weights(batch.label, batch.prev_action, self.inflection_coefficient)
        if self.blocked is not None:
            blocked = self.blocked(batch.episode, batch.step).to(batch.label.device)
            weight = blocked if weight is None else weight * blocked
        if self.dist.distributed:
            return self._step_share(batch, hidden, prev_action, weight)
        out = self.policy.forward_sequence(batch.observation.float().reshape(t, n, -1),
                                           encode_pointgoal(batch.goal.float()), prev_action, hidden,
                                           batch.masks)
        loss = bc_loss(out.logits, batch.label, batch.valid, weight)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.policy.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.stream.hidden = out.hidden.detach()
        return float(loss.detach()), float(bc_accuracy(out.logits.detach(), batch.label, batch.valid))

    def _step_share(self, batch: SequenceBatch, hidden: torch.Tensor, prev_action: torch.Tensor,
                    weight: torch.Tensor | None) -> tuple[float, float]:
        """:meth:`step` on this rank's lanes of the batch every rank built alike (module docstring). The
        batch's step counts are known to every rank, so the only collectives are the gradient average and
        one sum of the lanes' new hidden states with the logged loss and hits."""
        t, n = batch.action.shape
        world = self.dist.world_size
        share = shard_indices(n, self.dist.rank, world)
        lanes = slice(share.start, share.stop)
        mask = batch.valid.float() if weight is None else batch.valid.float() * weight.float()
        scale = world * mask[:, lanes].sum().clamp(min=1.0) / mask.sum().clamp(min=1.0)
        part = batch.lanes(lanes)
        out = self.policy.forward_sequence(part.observation.float().reshape(t, share.stop - share.start, -1),
                                           encode_pointgoal(part.goal.float()), prev_action[:, lanes],
                                           hidden[:, lanes], part.masks)
        loss = bc_loss(out.logits, part.label, part.valid, None if weight is None else weight[:, lanes]) * scale
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        all_reduce_gradients(self.policy.parameters())  # the mean of the rank gradients: the full batch's
        nn.utils.clip_grad_norm_(self.policy.parameters(), self.config.grad_clip)
        self.optimizer.step()
        hits = bc_accuracy(out.logits.detach(), part.label, part.valid) * part.valid.float().sum()
        whole = torch.zeros_like(self.stream.hidden)
        whole[:, lanes] = out.hidden.detach()
        summed = all_reduce_sum(torch.cat([whole.flatten(), torch.stack([loss.detach() / world, hits])]))
        self.stream.hidden = summed[:-2].view_as(whole)
        return float(summed[-2]), float(summed[-1] / batch.valid.float().sum().clamp(min=1.0))

    def run(self, resume: bool = True) -> BCResult:
        """Train up to ``config.iterations`` updates, checkpointing and validating on the way."""
        if resume:
            self.loop.resume(self.load_state_dict)
        broadcast_module(self.policy)  # every rank from rank 0's weights (a no-op for one process)
        self.policy.train()
        self.loop.run(self._update, self.state_dict, None if self.validate is None else self._validate)
        last = self.loop.last
        return BCResult(policy=self.policy, iterations=self.iteration, loss=last.get("loss", float("nan")),
                        accuracy=last.get("accuracy", float("nan")), validations=list(self.validations))

    def _update(self) -> dict[str, float]:
        loss, accuracy = self.step()  # looked up per call: a test may replace ``step`` on the instance
        return {"loss": loss, "accuracy": accuracy}

    def _validate(self, iteration: int) -> dict[str, Any]:
        assert self.validate is not None
        summary = self.validate(iteration)
        self.policy.train()
        return summary

    # -- checkpointing (the loop adds its kind, iteration, log window and validations) ------------------
    def state_dict(self) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
                "stream": self.stream.state_dict(), "seed": self.seed}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        where = str(self.checkpoint_path)
        if state.get("seed") != self.seed:
            raise CheckpointError(f"{where}: written with seed {state.get('seed')}, this run has seed {self.seed}")
        check_weights(self.policy, state["policy"], "policy", where)
        try:
            self.optimizer.load_state_dict(state["optimizer"])
        except (ValueError, KeyError) as err:
            raise CheckpointError(f"{where}: optimiser state does not match ({err})") from None
        self.stream.load_state_dict(state["stream"])

    def save(self) -> None:
        self.loop.save(self.state_dict)


__all__ = ["BCResult", "BCTrainer", "Validator", "encode_demonstrations"]
