"""Behavioural cloning for the recurrent policy (Stage 2): soft-label loss and truncated-BPTT batches.

**Loss.** Behavioural cloning treats the shortest-path expert as ground truth and navigation as
classification (Auto-Navigator Sec. 3.3; ``L_train`` / ``L_val`` of AN-Eq. 2-3 and AN-Eq. 13). Following SplitNet the
target is the expert's *soft* label, a probability vector over actions (several actions can be equally
good, e.g. turning left or right when the goal is behind); :func:`bc_loss` is the cross-entropy
``-sum_a p_expert(a) log pi(a)``, averaged over the valid (non-padding) steps. A hard label (an action
index) is the one-hot special case.

**Batches.** Demonstrations have different lengths; truncated BPTT wants fixed ``(T, N)`` tensors. We
use the language-model layout: ``N`` *lanes*, each lane a queue of whole episodes laid back to back, cut
into consecutive chunks of ``T`` steps; batch ``b`` holds chunk ``b`` of every lane. The chunks of an
episode are therefore consecutive batches in the same lane column, so the trainer **carries the hidden
state** (detached) from batch ``b`` to ``b + 1``, and ``masks == 0`` at each episode's first step resets it
exactly where a new episode begins. We chose carrying over "zeros plus burn-in per chunk" because it is
exact (every step sees its whole past episode, as in a rollout) and wastes no compute on burn-in steps;
its cost is that batches of one epoch must be visited in order, so the randomness comes from shuffling
the episode-to-lane assignment each epoch (pass a fresh ``rng``). The tail of each lane is padding:
``valid == 0`` there (excluded from the loss) and ``masks == 0`` (so its hidden state is well defined).

Note for the supernet (AN-Eq. 13 samples an architecture per iteration): a carried hidden state was computed
with the previous batch's encoder path. Either keep one architecture for a whole pass over the batches,
or pass a zero hidden state when the path changes (the first chunk then lacks the episode's past).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from autonav.errors import EpisodeError
from autonav.policy.recurrent import NO_ACTION
from autonav.sim.agent import Action


# ---------------------------------------------------------------------- loss
def bc_loss(logits: Tensor, target: Tensor, valid: Tensor | None = None, weight: Tensor | None = None) -> Tensor:
    """Cross-entropy of ``logits [..., A]`` against expert labels, averaged over ``valid`` steps.

    ``target`` is either soft labels ``[..., A]`` (float, rows summing to 1) or hard labels ``[...]``
    (integer action indices). ``valid [...]`` (bool or 0/1) drops padding; with no valid step the loss is
    0 (still differentiable), so an all-padding batch does not produce NaN. ``weight [...]`` (e.g.
    :func:`inflection_weights`) makes it a weighted mean over the valid steps.
    """
    log_probs = torch.log_softmax(logits, dim=-1)
    if target.dtype.is_floating_point:
        if target.shape != logits.shape:
            raise ValueError(f"soft labels: expected shape {tuple(logits.shape)}, got {tuple(target.shape)}")
        per_step = -(target.to(log_probs.dtype) * log_probs).sum(dim=-1)
    else:
        if target.shape != logits.shape[:-1]:
            raise ValueError(f"hard labels: expected shape {tuple(logits.shape[:-1])}, got {tuple(target.shape)}")
        per_step = -log_probs.gather(-1, target.long().unsqueeze(-1)).squeeze(-1)
    if valid is None and weight is None:
        return per_step.mean()
    if valid is None:
        valid = torch.ones_like(per_step)
    if valid.shape != per_step.shape:
        raise ValueError(f"valid: expected shape {tuple(per_step.shape)}, got {tuple(valid.shape)}")
    mask = valid.to(per_step.dtype)
    if weight is not None:
        if weight.shape != per_step.shape:
            raise ValueError(f"weight: expected shape {tuple(per_step.shape)}, got {tuple(weight.shape)}")
        mask = mask * weight.to(per_step.dtype)
    return (per_step * mask).sum() / mask.sum().clamp(min=1.0)


def is_inflection(label: Tensor, prev_action: Tensor) -> Tensor:
    """Steps where repeating the previous action is not among the expert's best actions (or there is none).

    An *inflection* in the sense of Wijmans et al. 2019 (EQA in photorealistic environments): most expert
    steps repeat the last action, so a per-step loss is dominated by "keep going" and the few steps where the
    expert changes its mind (a turn at a door, a turn away from a wall the learner ran into) count little.
    With soft labels ``[..., A]`` the test is ``label[prev] < max(label)``; ``prev_action`` is the action
    taken at the step before (:data:`NO_ACTION` at an episode start, which counts as an inflection).
    """
    start = prev_action < 0
    if not label.dtype.is_floating_point:  # hard labels: the expert's action differs from the last one
        return start | (label.long() != prev_action.long())
    taken = label.gather(-1, prev_action.clamp(min=0).long().unsqueeze(-1)).squeeze(-1)
    return start | (taken < label.amax(dim=-1))


def inflection_coefficient(demos: Sequence[Demonstration]) -> float:
    """Steps per inflection step over ``demos``: the weight an inflection gets so that inflections and the
    other steps weigh the same in total (Wijmans et al. 2019). 1.0 when every step is an inflection."""
    steps = inflections = 0
    for demo in demos:
        action = torch.as_tensor(np.asarray(demo.action), dtype=torch.long)
        prev = torch.cat([torch.full((1,), NO_ACTION, dtype=torch.long), action[:-1]])
        inflections += int(is_inflection(torch.as_tensor(np.asarray(demo.label)), prev).sum())
        steps += len(action)
    return steps / max(inflections, 1)


def inflection_weights(label: Tensor, prev_action: Tensor, coefficient: float) -> Tensor:
    """Per-step loss weights: ``coefficient`` at inflection steps (:func:`is_inflection`), 1 elsewhere."""
    return is_inflection(label, prev_action).float() * (float(coefficient) - 1.0) + 1.0  # on label's device


def blocked_steps(goal: np.ndarray, action: np.ndarray, atol: float = 1e-4) -> np.ndarray:
    """``[L]`` bool: step ``t`` follows a forward action that did not move the agent.

    Read from the observations alone: a forward step changes neither the goal nor the heading, so when
    the GPS+compass reading ``goal[t]`` equals ``goal[t - 1]`` the step was stopped by an obstacle. The
    expert never walks into one (its demonstrations have no such step), so these are the states a
    learner reaches only by its own mistake, and where it must turn rather than push on.
    """
    goal = np.asarray(goal, dtype=np.float64)
    action = np.asarray(action)
    out = np.zeros(len(action), dtype=bool)
    if len(action) > 1:
        out[1:] = (action[:-1] == Action.MOVE_FORWARD) & (np.abs(goal[1:] - goal[:-1]).max(axis=-1) <= atol)
    return out


class BlockedWeights:
    """Per-step loss weights over a fixed set of demonstrations: ``weight`` at :func:`blocked_steps`, 1
    elsewhere, looked up by a batch's ``(episode, step)`` indices.

    DAgger's rollouts are the only data with blocked states (a fraction of a percent of its aggregate), and
    they are where failing episodes end: the learner pushes on against an obstacle until the step limit.
    Weighting them is importance on the rare states that end episodes, as inflection weighting is for the
    rare turns.
    """

    def __init__(self, demos: Sequence[Demonstration], weight: float) -> None:
        flags = [blocked_steps(d.goal, d.action) for d in demos]
        self.offsets = torch.as_tensor(np.cumsum([0] + [len(f) for f in flags[:-1]]), dtype=torch.long)
        flat = np.concatenate(flags) if flags else np.zeros(0, dtype=bool)
        self.weights = torch.where(torch.as_tensor(flat), float(weight), 1.0).float()
        self.count = int(flat.sum())

    def __call__(self, episode: Tensor, step: Tensor) -> Tensor:
        """Weights ``[T, N]`` for a batch's indices (1 on padding, where ``episode == -1``)."""
        pad = episode < 0
        index = self.offsets[episode.clamp(min=0)] + step.clamp(min=0)
        return torch.where(pad, torch.ones(()), self.weights[index])


def bc_accuracy(logits: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
    """Fraction of valid steps where the argmax action is the expert's (argmax of soft labels) - for logs."""
    expert = target.argmax(dim=-1) if target.dtype.is_floating_point else target.long()
    hit = (logits.argmax(dim=-1) == expert).float()
    if valid is None:
        return hit.mean()
    weight = valid.float()
    return (hit * weight).sum() / weight.sum().clamp(min=1.0)


def one_hot_labels(actions: np.ndarray, num_actions: int) -> np.ndarray:
    """Hard actions ``[L]`` -> float32 one-hot soft labels ``[L, A]``."""
    return np.eye(num_actions, dtype=np.float32)[np.asarray(actions, dtype=np.int64)]


# ---------------------------------------------------------------------- demonstrations and chunking
@dataclass(frozen=True)
class Demonstration:
    """One expert episode of length ``L``, all arrays indexed by step.

    ``observation`` is whatever the policy's input is made from: encoder features ``[L, D]`` (frozen
    encoder, precomputed) or raw frames ``[L, H, W, C]``. ``action`` is the action actually *taken* at
    each step (it becomes the next step's previous action); ``label`` is the expert's target there -
    soft ``[L, A]`` float or hard ``[L]`` int. They differ when data is collected with noise or DAgger.
    """

    observation: np.ndarray
    goal: np.ndarray
    action: np.ndarray
    label: np.ndarray

    def __len__(self) -> int:
        return int(len(self.action))


@dataclass(frozen=True)
class ChunkPlan:
    """Index layout of all batches of one epoch: entry ``[b, t, n]`` is step ``step[b, t, n]`` of episode
    ``episode[b, t, n]`` (both -1 for padding). Pure indices, so batches are gathered lazily."""

    episode: np.ndarray  # [B, T, N] int64
    step: np.ndarray  # [B, T, N] int64

    @property
    def num_batches(self) -> int:
        return int(self.episode.shape[0])

    @property
    def chunk_len(self) -> int:
        return int(self.episode.shape[1])

    @property
    def num_lanes(self) -> int:
        return int(self.episode.shape[2])


@dataclass(frozen=True)
class SequenceBatch:
    """One ``(T, N)`` batch, time-major like :meth:`RecurrentPolicy.forward_sequence`."""

    observation: Tensor  # [T, N, ...] (dtype of the demonstrations, e.g. uint8 frames)
    goal: Tensor  # [T, N, G]
    prev_action: Tensor  # [T, N] long, NO_ACTION at episode starts and padding
    action: Tensor  # [T, N] long, the action taken
    label: Tensor  # [T, N, A] soft or [T, N] hard expert labels
    masks: Tensor  # [T, N] float, 0 = episode start or padding
    valid: Tensor  # [T, N] bool, False on padding
    episode: Tensor  # [T, N] long, demonstration index (-1 on padding)
    step: Tensor  # [T, N] long, step within the episode (-1 on padding)

    def to(self, device: torch.device | str) -> SequenceBatch:
        """Copy of the batch with every tensor on ``device``."""
        return SequenceBatch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def lanes(self, index: slice) -> SequenceBatch:
        """The lanes ``index`` of every field (a data-parallel rank's share of the batch)."""
        return SequenceBatch(**{f.name: getattr(self, f.name)[:, index] for f in fields(self)})


def plan_chunks(
    lengths: Sequence[int], chunk_len: int, num_lanes: int, rng: np.random.Generator | None = None
) -> ChunkPlan:
    """Lay episodes of the given lengths into ``num_lanes`` lanes and cut them into ``chunk_len`` chunks.

    Episodes are taken in random order (``rng``; input order if None) and each goes to the lane with the
    fewest steps so far, which keeps lanes balanced and padding small. Every step of every episode appears
    exactly once, in order, and an episode's chunks are consecutive batches of one lane.
    """
    if chunk_len < 1:
        raise ValueError(f"chunk_len must be >= 1, got {chunk_len}")
    if num_lanes < 1:
        raise ValueError(f"num_lanes must be >= 1, got {num_lanes}")
    if any(int(length) < 1 for length in lengths):
        raise EpisodeError("demonstrations: every episode needs at least one step")
    order = np.arange(len(lengths)) if rng is None else rng.permutation(len(lengths))
    lanes: list[list[int]] = [[] for _ in range(num_lanes)]
    totals = np.zeros(num_lanes, dtype=np.int64)
    for ep in order:
        lane = int(np.argmin(totals))
        lanes[lane].append(int(ep))
        totals[lane] += int(lengths[ep])
    num_batches = max(1, -(-int(totals.max(initial=0)) // chunk_len))
    flat = num_batches * chunk_len
    episode = np.full((flat, num_lanes), -1, dtype=np.int64)
    step = np.full((flat, num_lanes), -1, dtype=np.int64)
    for lane, eps in enumerate(lanes):
        pos = 0
        for ep in eps:
            length = int(lengths[ep])
            episode[pos : pos + length, lane] = ep
            step[pos : pos + length, lane] = np.arange(length)
            pos += length
    shape = (num_batches, chunk_len, num_lanes)
    return ChunkPlan(episode.reshape(shape), step.reshape(shape))


def _check_demonstrations(demos: Sequence[Demonstration]) -> None:
    for i, demo in enumerate(demos):
        length = len(demo.action)
        for name in ("observation", "goal", "label"):
            got = len(getattr(demo, name))
            if got != length:
                raise EpisodeError(f"demonstration {i}: {name} has {got} steps but action has {length}")


def _runs(plan: ChunkPlan, index: int) -> list[tuple[int, int, int, int, int]]:
    """Contiguous pieces ``(lane, t0, t1, episode, step0)`` of batch ``index``: one slice copy each."""
    ep = plan.episode[index]
    st = plan.step[index]
    runs = []
    for lane in range(ep.shape[1]):
        col = ep[:, lane]
        cuts = np.flatnonzero(np.diff(col) != 0) + 1
        for t0, t1 in zip([0, *cuts.tolist()], [*cuts.tolist(), len(col)]):
            if col[t0] >= 0:
                runs.append((lane, t0, t1, int(col[t0]), int(st[t0, lane])))
    return runs


def gather_batch(demos: Sequence[Demonstration], plan: ChunkPlan, index: int) -> SequenceBatch:
    """Build batch ``index`` of ``plan`` as tensors (observations keep their dtype, e.g. uint8 frames)."""
    ep = plan.episode[index]
    st = plan.step[index]
    t_len, n = ep.shape
    runs = _runs(plan, index)
    first = demos[runs[0][3]] if runs else demos[0]

    def gather(name: str, dtype: np.dtype | None = None) -> np.ndarray:
        sample = np.asarray(getattr(first, name))
        out = np.zeros((t_len, n, *sample.shape[1:]), dtype=dtype or sample.dtype)
        for lane, t0, t1, e, s0 in runs:
            out[t0:t1, lane] = np.asarray(getattr(demos[e], name))[s0 : s0 + t1 - t0]
        return out

    prev = np.full((t_len, n), NO_ACTION, dtype=np.int64)
    for lane, t0, t1, e, s0 in runs:
        actions = np.asarray(demos[e].action)
        lo = max(s0, 1)  # step 0 keeps NO_ACTION
        prev[t0 + lo - s0 : t1, lane] = actions[lo - 1 : s0 + t1 - t0 - 1]
    valid = ep >= 0
    masks = (valid & (st > 0)).astype(np.float32)
    return SequenceBatch(
        observation=torch.from_numpy(gather("observation")),
        goal=torch.from_numpy(gather("goal")),
        prev_action=torch.from_numpy(prev),
        action=torch.from_numpy(gather("action", np.dtype(np.int64))),
        label=torch.from_numpy(gather("label")),
        masks=torch.from_numpy(masks),
        valid=torch.from_numpy(valid),
        episode=torch.from_numpy(ep.copy()),
        step=torch.from_numpy(st.copy()),
    )


def iter_bptt_batches(
    demos: Sequence[Demonstration], chunk_len: int, num_lanes: int, rng: np.random.Generator | None = None
) -> Iterator[SequenceBatch]:
    """All ``(T, N)`` batches of one epoch, in the order the hidden state must be carried through.

    Typical loop: ``h = policy.initial_hidden(num_lanes)``; for each batch, ``out =
    policy.forward_sequence(feat, goal, b.prev_action, h, b.masks)``, ``bc_loss(out.logits, b.label,
    b.valid)``, step, then ``h = out.hidden.detach()``.
    """
    if not demos:
        raise EpisodeError("demonstrations: no episodes given")
    _check_demonstrations(demos)
    plan = plan_chunks([len(d) for d in demos], chunk_len, num_lanes, rng)
    for index in range(plan.num_batches):
        yield gather_batch(demos, plan, index)


__all__ = [
    "ChunkPlan",
    "Demonstration",
    "SequenceBatch",
    "bc_accuracy",
    "bc_loss",
    "gather_batch",
    "inflection_coefficient",
    "inflection_weights",
    "is_inflection",
    "iter_bptt_batches",
    "one_hot_labels",
    "plan_chunks",
]
