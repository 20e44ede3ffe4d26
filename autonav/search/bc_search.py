"""Stage 2 of Auto-Navigator (Algorithm 1): search the encoder by behavioural cloning, encoder frozen.

Read top to bottom:

1. the supernet's weights ω_f come from Stage 1 and are frozen throughout (no grad, no optimiser);
2. until the budget is spent, alternate
   (a) a β update on a D_V batch: two paths per layer drawn from softmax(β), their outputs mixed by the
       softmax of the two drawn logits (AN-Eq. 11 with N = 2), BC loss back-propagated to β (AN-Eq. 12);
   (b) a policy update on a D_T batch: one path drawn uniformly (SPOS, AN-Eq. 13), features computed
       without grad, BC loss back-propagated to the GRU policy ω_π only;
3. derive α* = argmax β per layer (AN-Eq. 14).

Step (a) runs only after ``warmup_iterations`` policy updates and then once every ``arch_every`` policy
updates. Its optimiser is :class:`MaskedAdam`: AN-Eq. 11-12 update the two drawn logits of a layer "as if
the others did not exist", so an undrawn logit keeps its value, its Adam moments and its step count
bitwise (plain Adam would still move it by momentum and weight decay: 30 % of all β motion, issue 11).

Both splits are walked in truncated-BPTT chunks (:func:`autonav.policy.bc.plan_chunks`); each split
carries its own detached GRU state from chunk to chunk of the same lanes, so long episodes keep their
context. The carried state was computed under the previous update's path: that is inherent to
re-sampling the path at every update (AN-Eq. 13), and the hidden state is detached anyway.

The loop is :class:`autonav.utils.training.TrainingLoop`: its checkpoint (kind ``bc-search``) holds the
policy, β, both optimisers, the path generator, each split's position and carried state and the β history
besides the loop's own (iteration, log window), so a killed search resumes to exactly the result an
uninterrupted one gets. ``beta_history.json`` is rewritten whenever the β history grows.

**Data parallel** (redesign issue 14; under ``torchrun``, :mod:`autonav.utils.distributed`). A step's batch is
``lanes`` sequences of ``chunk_len`` steps; the world size W must divide ``search.lanes`` (else a one-line
:class:`~autonav.errors.ConfigError`). Every rank walks both streams in full, as one process does, and keeps
its contiguous share of N/W lanes (and of the carried GRU state, which is per lane). The BC loss of a share
is its mean over the share's valid steps, so it is scaled by W * (valid steps in the share) / (valid steps in
the batch): the mean of the rank gradients, one all-reduce for β before the :class:`MaskedAdam` step and one
for ω_π before clipping and the Adam step, is the full-batch gradient, and W ranks at N/W lanes take the
steps of one process at N lanes, up to float rounding. The lanes' new GRU states are summed back into the
whole ``[1, N, H]`` state on every rank, so each rank's stream (and rank 0's checkpoint) holds all lanes.
The supernet stays in eval mode (ω_f frozen), so its BatchNorm layers use their running statistics and no
statistic couples the lanes.

The paths are the same on every rank without any communication, as in Stage 1: both strategies draw from
``path_generator``, seeded from ``seed`` on every rank (restored from the same checkpoint on a resume), in
the same order. The uniform policy path (AN-Eq. 13) depends on the generator alone; the two-path draw
(AN-Eq. 11) also reads softmax(β), and β is bitwise the same on every rank: it starts from rank 0's values
(broadcast once at the start, after any resume) and every rank applies the same deterministic MaskedAdam
step to the same all-reduced gradient. We chose this over broadcasting rank 0's draw because it needs no
collective per draw and the generator state in rank 0's checkpoint is then every rank's. Rank 0 alone
writes (``checkpoint.pt``, ``beta_history.json``, TensorBoard); the logged losses are the means over the
whole batch, and every rank ends with the same β, policy and history.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from autonav.policy.bc import SequenceBatch, bc_accuracy, bc_loss, gather_batch, plan_chunks
from autonav.policy.chunks import ChunkStream
from autonav.policy.demos import DemoSet
from autonav.policy.recurrent import POINTGOAL_DIM, RecurrentPolicy, encode_pointgoal
from autonav.search.config import BCSearchConfig
from autonav.sim.agent import NUM_MOTION_ACTIONS
from autonav.search_space.spaces import sample_architectures
from autonav.search_space.strategies import FixedPath, PathChoice, SamplingStrategy, TwoPath, UniformPath
from autonav.search_space.supernet import Supernet
from autonav.utils.checkpoint import atomic_write_json
from autonav.utils.distributed import (
    all_reduce_gradients,
    all_reduce_sum,
    barrier,
    broadcast_module,
    check_divisible,
    context,
    shard_indices,
)
from autonav.utils.training import TrainingLoop

NUM_ACTIONS = NUM_MOTION_ACTIONS  # PointNav without STOP (the seed's setting); a name kept for its importers
KIND = "bc-search"
_SPLIT_SALT = {"train": 11, "val": 13}


class MaskedAdam(torch.optim.Optimizer):
    """Adam (L2 weight decay, as ``torch.optim.Adam``) that updates only the entries a step's masks name.

    AN-Eq. 11-12 restrict the β update to the two drawn paths of each layer "as if the others did not
    exist". With one logit vector per layer, plain Adam cannot do that: an undrawn logit has gradient 0,
    but its momentum and the decay term still move it. Here every entry has its own first and second
    moments *and its own step count* (the bias correction), and a step reads and writes only the masked
    entries, so an entry's trajectory depends only on the steps where it was drawn; the others are left
    bitwise as they were. With every mask all True it is ``torch.optim.Adam``.
    """

    def __init__(self, params: Iterable[Tensor], lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8, weight_decay: float = 0.0) -> None:
        if lr <= 0 or eps <= 0 or weight_decay < 0 or not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError(f"MaskedAdam: lr {lr}, betas {betas}, eps {eps}, weight_decay {weight_decay} out of range")
        super().__init__(params, {"lr": lr, "betas": tuple(betas), "eps": eps, "weight_decay": weight_decay})

    def _state(self, p: Tensor) -> dict[str, Tensor]:
        state = self.state[p]
        if not state:
            state["step"] = torch.zeros_like(p, dtype=torch.float64)
            state["exp_avg"] = torch.zeros_like(p)
            state["exp_avg_sq"] = torch.zeros_like(p)
        elif state["step"].shape != p.shape:  # a torch.optim.Adam state (one step count per tensor)
            state["step"] = torch.full_like(p, float(state["step"]), dtype=torch.float64)
        return state

    @torch.no_grad()
    def step(self, masks: Sequence[Tensor]) -> None:  # type: ignore[override]
        """One Adam step on the entries where ``masks`` (one bool tensor per parameter, in order) is True."""
        params = [p for group in self.param_groups for p in group["params"]]
        if len(masks) != len(params):
            raise ValueError(f"MaskedAdam.step: {len(masks)} masks for {len(params)} parameters")
        groups = [group for group in self.param_groups for _ in group["params"]]
        for p, mask, group in zip(params, masks, groups):
            if p.grad is None or not bool(mask.any()):
                continue
            beta1, beta2 = group["betas"]
            state = self._state(p)
            grad = p.grad[mask] + group["weight_decay"] * p[mask]
            step = state["step"][mask] + 1.0
            exp_avg = state["exp_avg"][mask].lerp(grad, 1.0 - beta1)
            exp_avg_sq = state["exp_avg_sq"][mask].mul(beta2).addcmul(grad, grad, value=1.0 - beta2)
            step_size = (group["lr"] / (1.0 - beta1 ** step)).to(p.dtype)
            bias_correction2_sqrt = (1.0 - beta2 ** step).sqrt().to(p.dtype)
            denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add(group["eps"])
            p[mask] = p[mask] - step_size * (exp_avg / denom)
            state["step"][mask] = step
            state["exp_avg"][mask] = exp_avg
            state["exp_avg_sq"][mask] = exp_avg_sq


def drawn_masks(paths: Sequence[PathChoice], logits: Sequence[Tensor]) -> list[Tensor]:
    """One bool mask per layer's β vector: True at the candidates ``paths`` ran (AN-Eq. 11's drawn paths)."""
    masks = []
    for choice, beta in zip(paths, logits, strict=True):
        mask = torch.zeros(beta.shape, dtype=torch.bool, device=beta.device)
        mask[list(choice.indices)] = True
        masks.append(mask)
    return masks


def batch_images(batch: SequenceBatch) -> Tensor:
    """``[T, N, H, W, C]`` stored observations -> encoder input ``[T*N, C, H, W]`` float32."""
    obs = batch.observation
    t, n = obs.shape[:2]
    return obs.reshape(t * n, *obs.shape[2:]).permute(0, 3, 1, 2).float().contiguous()


def policy_input_dim(supernet: Supernet, feature_source: str) -> int:
    """Width of what the search's policy reads: the projection f(o_t) or the flattened last feature map."""
    return supernet.feature_dim if feature_source == "projection" else supernet.projection.in_features


def policy_loss(
    supernet: Supernet, policy: RecurrentPolicy, strategy: SamplingStrategy, batch: SequenceBatch,
    hidden: Tensor, grad_to_encoder: bool, feature_source: str = "projection",
) -> tuple[Tensor, Tensor, Tensor]:
    """BC loss of one chunk batch through ``strategy``'s path(s); returns (loss, accuracy, last hidden).

    ``feature_source`` ``map`` feeds the flattened feature map, so the policy's first layer is the projection
    and is trained for the task, as the retrain protocol's BC trains it (``retrain.feature_source: map``)."""
    t, n = batch.action.shape
    context = contextlib.nullcontext() if grad_to_encoder else torch.no_grad()
    with context:
        out = strategy(supernet, batch_images(batch))
        feature = out.feature if feature_source == "projection" else out.feature_map.flatten(1)
    out = policy.forward_sequence(
        feature.reshape(t, n, -1), encode_pointgoal(batch.goal.float()), batch.prev_action, hidden, batch.masks
    )
    loss = bc_loss(out.logits, batch.label, batch.valid)
    return loss, bc_accuracy(out.logits.detach(), batch.label, batch.valid), out.hidden.detach()


def shard_lanes(batch: SequenceBatch, hidden: Tensor, rank: int, world: int) -> tuple[SequenceBatch, Tensor, float]:
    """Rank ``rank``'s contiguous share of the lanes of ``batch`` and of ``hidden [1, N, H]``, and the scale of
    its BC loss (module docstring): W * valid steps in the share / valid steps in the batch (1 where the
    batch has none, the loss is then 0), so the rank mean of the scaled losses is the full-batch loss."""
    lanes = shard_indices(int(batch.action.shape[1]), rank, world)
    part = slice(lanes.start, lanes.stop)
    share = batch.lanes(part)
    total = float(batch.valid.sum())
    scale = world * float(share.valid.sum()) / total if total > 0 else 1.0
    return share, hidden[:, part], scale


def join_lanes(share: Tensor, lanes: int, rank: int, world: int) -> Tensor:
    """The whole ``[1, N, H]`` state from every rank's ``[1, N/W, H]`` share: each rank puts its own in
    place of zeros and the sum over ranks fills every lane (exactly: x + 0 = x)."""
    rows = shard_indices(lanes, rank, world)
    whole = share.new_zeros(share.shape[0], lanes, *share.shape[2:])
    whole[:, rows.start:rows.stop] = share
    return all_reduce_sum(whole)


@dataclass
class SearchResult:
    """What Stage 2 produced."""

    arch: tuple[int, ...]
    """α*, one op index per searchable layer (AN-Eq. 14)."""
    probabilities: list[list[float]]
    """softmax(β) per layer at the end."""
    history: list[dict[str, Any]]
    """softmax(β) per layer over the search (``{"iteration": k, "probs": [...]}``)."""
    policy: RecurrentPolicy


class BCSearch:
    """Algorithm 1's search loop over a frozen supernet (see the module docstring)."""

    def __init__(
        self, supernet: Supernet, train: DemoSet, val: DemoSet, config: BCSearchConfig, seed: int,
        out_dir: str | Path, writer: Any | None = None, progress: bool = True,
    ) -> None:
        self.dist = context()  # world size 1 without torchrun: every rank-specific branch is skipped
        check_divisible("search.lanes", config.lanes, self.dist.world_size)
        self.supernet, self.config, self.seed = supernet, config, seed
        self.out_dir = Path(out_dir)
        self.writer = writer if self.dist.main else None
        # ω_f frozen throughout (Algorithm 1); β is the only supernet tensor that learns.
        supernet.set_weights_trainable(False)
        supernet.set_arch_trainable(True)
        supernet.eval()
        torch.manual_seed(seed)
        self.policy = RecurrentPolicy(policy_input_dim(supernet, config.feature_source), POINTGOAL_DIM, NUM_ACTIONS,
                                      config.hidden_size)
        self.policy_optimizer = torch.optim.Adam(
            self.policy.parameters(), lr=config.policy_lr, betas=config.policy_betas
        )
        # Adam on the drawn logits only (AN-Eq. 11-12): undrawn ones keep value, moments and step count.
        self.arch_optimizer = MaskedAdam(
            supernet.arch_parameters(), lr=config.arch_lr, betas=config.arch_betas,
            weight_decay=config.arch_weight_decay,
        )
        # Seeded alike on every rank: the same paths everywhere without communication (module docstring).
        self.path_generator = torch.Generator().manual_seed(seed)
        self.uniform = UniformPath(generator=self.path_generator)
        self.two_path = TwoPath(generator=self.path_generator)
        h = config.hidden_size
        self.train_stream = ChunkStream(train, config.chunk_len, config.lanes, h, seed, _SPLIT_SALT["train"])
        self.val_stream = ChunkStream(val, config.chunk_len, config.lanes, h, seed, _SPLIT_SALT["val"])
        self.loop = TrainingLoop(KIND, self.out_dir / "checkpoint.pt", config.iterations, log_every=config.log_every,
                                 checkpoint_every=config.checkpoint_every, writer=self.writer, prefix="stage2",
                                 progress=progress, desc="stage 2: BC search", main=self.dist.main)
        self.history: list[dict[str, Any]] = []
        """softmax(β) at iteration 0 and every ``log_every`` policy updates."""

    @property
    def iteration(self) -> int:
        return self.loop.iteration

    # -- the two alternating steps -------------------------------------------------------------------
    def arch_step(self) -> float:
        """Step (a): update β on a D_V batch with two sampled paths per layer (AN-Eq. 11-12)."""
        batch, hidden, scale = self._share(*self.val_stream.next())
        with _frozen(self.policy):
            loss, _, last = policy_loss(
                self.supernet, self.policy, self.two_path, batch, hidden, grad_to_encoder=True,
                feature_source=self.config.feature_source,
            )
            self.val_stream.hidden = self._join(last)
            self.arch_optimizer.zero_grad(set_to_none=True)
            (loss * scale).backward()  # scale 1 in a world of one: the same gradient bitwise
            beta = self.supernet.arch_parameters()
            all_reduce_gradients(beta)  # the full-batch gradient of β on every rank
            # AN-Eq. 12 on the two drawn logits per layer only, "as if the others did not exist" (AN-Eq. 11)
            self.arch_optimizer.step(drawn_masks(self.two_path.last_paths, beta))
        return self._batch_mean(scale, loss)[0]

    def policy_step(self) -> tuple[float, float]:
        """Step (b): update ω_π on a D_T batch through one uniformly sampled path (AN-Eq. 13)."""
        batch, hidden, scale = self._share(*self.train_stream.next())
        loss, acc, last = policy_loss(
            self.supernet, self.policy, self.uniform, batch, hidden, grad_to_encoder=False,
            feature_source=self.config.feature_source,
        )
        self.train_stream.hidden = self._join(last)
        self.policy_optimizer.zero_grad(set_to_none=True)
        (loss * scale).backward()
        all_reduce_gradients(self.policy.parameters())  # clip and step on the full-batch gradient
        nn.utils.clip_grad_norm_(self.policy.parameters(), self.config.grad_clip)
        self.policy_optimizer.step()
        loss_mean, acc_mean = self._batch_mean(scale, loss, acc)
        return loss_mean, acc_mean

    # -- this rank's share of a batch (module docstring); the identity in a world of one ---------------
    def _share(self, batch: SequenceBatch, hidden: Tensor) -> tuple[SequenceBatch, Tensor, float]:
        if not self.dist.distributed:
            return batch, hidden, 1.0
        return shard_lanes(batch, hidden, self.dist.rank, self.dist.world_size)

    def _join(self, hidden: Tensor) -> Tensor:
        """The carried GRU state of every lane, from this rank's lanes."""
        if not self.dist.distributed:
            return hidden
        return join_lanes(hidden, self.config.lanes, self.dist.rank, self.dist.world_size)

    def _batch_mean(self, scale: float, *means: Tensor) -> list[float]:
        """Full-batch values of this share's ``means`` (valid-step means, as the loss): the rank mean of
        ``scale * mean``, one all-reduce; the values themselves in a world of one."""
        if not self.dist.distributed:
            return [float(v.detach()) for v in means]
        scaled = torch.stack([v.detach().float() * scale for v in means])
        return [float(v) for v in all_reduce_sum(scaled) / self.dist.world_size]

    def step(self) -> dict[str, float]:
        """One iteration: (b), then (a) once past the warm-up and every ``arch_every``; β history when due."""
        cfg = self.config
        loss, acc = self.policy_step()
        iteration = self.iteration + 1  # the update just made
        values = {"policy_bc_loss": loss, "policy_bc_accuracy": acc}
        # the β step only where α* is β's argmax (search.derive: beta); the other rules score paths afterwards
        if cfg.derive == "beta" and iteration > cfg.warmup_iterations and iteration % cfg.arch_every == 0:
            values["arch_bc_loss"] = self.arch_step()
        if iteration % cfg.log_every == 0:
            self._record_history(iteration)
        return values

    # -- the loop --------------------------------------------------------------------------------------
    def run(self, resume: bool = True) -> SearchResult:
        """Alternate (a) and (b) up to ``config.iterations`` policy updates, checkpointing as it goes."""
        if resume:
            self.loop.resume(self.load_state_dict)  # every rank reads rank 0's checkpoint
        broadcast_module(self.supernet, self.policy)  # every rank starts from rank 0's weights and β
        if self.iteration == 0:
            self._record_history(0)
        self.loop.run(self.step, self.state_dict)
        barrier()  # every rank returns once rank 0's checkpoint and β history are written
        history = list(self.history)
        if history[-1]["iteration"] != self.iteration:  # the plot ends at the final beta
            history.append(self._history_entry(self.iteration))
        return SearchResult(
            arch=self.supernet.derive(),
            probabilities=[p.tolist() for p in self.supernet.arch_probabilities()],
            history=history,
            policy=self.policy,
        )

    @property
    def checkpoint_path(self) -> Path:
        return self.loop.path

    def _history_entry(self, iteration: int) -> dict[str, Any]:
        return {"iteration": iteration,
                "probs": [[round(v, 6) for v in p.tolist()] for p in self.supernet.arch_probabilities()]}

    def _record_history(self, iteration: int) -> None:
        """Append softmax(β); rank 0 rewrites ``beta_history.json`` and logs the largest probability per layer."""
        self.history.append(self._history_entry(iteration))
        if not self.dist.main:
            return
        atomic_write_json(self.out_dir / "beta_history.json", {"space": self.supernet.space.name,
                                                               "candidates": _candidates(self.supernet),
                                                               "history": self.history})
        if iteration > 0 and self.writer is not None:
            for layer, probs in enumerate(self.supernet.arch_probabilities()):
                self.writer.add_scalar(f"stage2/max_prob/layer{layer}", float(probs.max()), iteration)

    # -- checkpointing (the loop adds its kind, iteration and log window) -----------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy.state_dict(),
            "beta": [b.detach().clone() for b in self.supernet.arch_parameters()],
            "policy_optimizer": self.policy_optimizer.state_dict(),
            "arch_optimizer": self.arch_optimizer.state_dict(),
            "path_generator": self.path_generator.get_state(),
            "train_stream": self.train_stream.state_dict(),
            "val_stream": self.val_stream.state_dict(),
            "beta_history": self.history,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        with torch.no_grad():
            for b, saved in zip(self.supernet.arch_parameters(), state["beta"]):
                b.copy_(saved)
        self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        self.arch_optimizer.load_state_dict(state["arch_optimizer"])
        self.path_generator.set_state(state["path_generator"])
        self.train_stream.load_state_dict(state["train_stream"])
        self.val_stream.load_state_dict(state["val_stream"])
        self.history = list(state["beta_history"])

    def save(self) -> None:
        self.loop.save(self.state_dict)


@contextlib.contextmanager
def _frozen(module: nn.Module) -> Iterator[None]:
    """Temporarily stop gradients into ``module``'s parameters (the β step must not touch ω_π)."""
    flags = [p.requires_grad for p in module.parameters()]
    module.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(module.parameters(), flags):
            p.requires_grad_(flag)


def _candidates(supernet: Supernet) -> list[list[str]]:
    return [list(supernet.space.candidates(i)) for i in range(supernet.space.num_layers)]


@torch.no_grad()
def bc_validation_loss(
    supernet: Supernet, policy: RecurrentPolicy, arch: tuple[int, ...], demos: DemoSet, chunk_len: int, lanes: int,
    feature_source: str = "projection",
) -> tuple[float, float]:
    """Mean BC loss and accuracy of the single path ``arch`` over every step of ``demos`` (fixed order).

    The evidence that the search beats chance: the derived α* should have a lower D_V loss than most
    uniformly random architectures evaluated the same way.
    """
    plan = plan_chunks([len(d) for d in demos.demos], chunk_len, lanes, rng=None)
    strategy = FixedPath(arch)
    hidden = policy.initial_hidden(lanes)
    total_loss = total_acc = total_steps = 0.0
    for index in range(plan.num_batches):
        batch = gather_batch(demos.demos, plan, index)
        loss, acc, hidden = policy_loss(supernet, policy, strategy, batch, hidden, grad_to_encoder=False,
                                        feature_source=feature_source)
        steps = float(batch.valid.sum())
        total_loss += float(loss) * steps
        total_acc += float(acc) * steps
        total_steps += steps
    return total_loss / total_steps, total_acc / total_steps


@dataclass
class RandomComparison:
    """D_V BC loss of α* against uniformly random architectures, all evaluated the same way."""

    derived_loss: float
    random_archs: list[tuple[int, ...]]
    random_losses: list[float]

    @property
    def rank(self) -> int:
        """1 = α* has the lowest loss of all."""
        return 1 + sum(loss < self.derived_loss for loss in self.random_losses)

    def to_dict(self) -> dict[str, Any]:
        return {"derived_val_bc_loss": self.derived_loss, "random_archs": [list(a) for a in self.random_archs],
                "random_val_bc_losses": self.random_losses, "rank": self.rank, "of": len(self.random_losses) + 1,
                "random_median_val_bc_loss": float(np.median(self.random_losses)) if self.random_losses else None}


def compare_with_random(
    supernet: Supernet, policy: RecurrentPolicy, arch: tuple[int, ...], demos: DemoSet, num_random: int, seed: int,
    chunk_len: int, lanes: int, feature_source: str = "projection",
) -> RandomComparison:
    """The search-beats-chance check: α* and ``num_random`` distinct random architectures (never α*)."""
    derived, _ = bc_validation_loss(supernet, policy, arch, demos, chunk_len, lanes, feature_source)
    drawn = sample_architectures(supernet.space, num_random + 1, seed) if num_random else []
    archs = [a for a in drawn if a != tuple(arch)][:num_random]
    losses = [bc_validation_loss(supernet, policy, a, demos, chunk_len, lanes, feature_source)[0] for a in archs]
    return RandomComparison(derived, archs, losses)
