"""The seed's symmetry (§5.2): swap the observation and the target, and map each action to its inverse.

The siamese trunk embeds both pictures alike, but the fusion layer sees the target embedding only ever in
its second half; swapping the two inputs with probability 1/2 during DAgger exposes both halves to views and
targets, which the seed finds lets the agent reach targets it was not trained on. With the inputs swapped
the label becomes the inverse action: in the seed's 4-action THOR set forward and backward are each other's
inverse, and turning left and right are.

**Forward has no inverse here.** The project's action set is forward, left, right (``Discrete(3)``, no
backward), so a swapped sample keeps the expert's turning mass with left and right exchanged and loses
its forward mass. What happens to a sample whose expert label is forward only (no turning mass) is
``dsac.dagger.forward``:

* ``drop`` (default): the swapped sample is removed from the loss (weight 0); its inputs are still swapped,
  so a recurrent head's state runs through it as it would;
* ``unswapped``: that sample is not swapped and keeps its own label and weight.

A sample whose label mixes forward and a turn is always swapped, with the turning mass renormalised. The
rule is applied after the Bernoulli(p) draw, so about ``p`` of the turning samples and, under ``drop``,
``p`` of the forward-only samples leave the loss.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from autonav.sim.agent import Action

INVERSE_ACTION: dict[int, int | None] = {int(Action.MOVE_FORWARD): None, int(Action.TURN_LEFT): int(Action.TURN_RIGHT),
                                         int(Action.TURN_RIGHT): int(Action.TURN_LEFT)}
"""Each motion action's inverse; forward has none in the 3-action set."""

_PERMUTATION = [int(Action.MOVE_FORWARD), int(Action.TURN_RIGHT), int(Action.TURN_LEFT)]
"""Index ``a`` of a swapped label reads the original label at ``_PERMUTATION[a]`` (left <-> right)."""


class SwappedBatch(NamedTuple):
    """Inputs and labels after the swap; ``swapped`` marks the samples whose inputs were exchanged."""

    view: Tensor
    goal: Tensor
    label: Tensor
    weight: Tensor
    swapped: Tensor


def inverse_label(label: Tensor) -> tuple[Tensor, Tensor]:
    """The label of a swapped sample (``[..., 3]`` action distribution): turning mass with left and right
    exchanged and renormalised, forward's mass removed; and whether any turning mass was there to keep."""
    inv = label[..., _PERMUTATION].clone()
    inv[..., int(Action.MOVE_FORWARD)] = 0.0
    mass = inv.sum(-1, keepdim=True)
    has_turn = mass.squeeze(-1) > 0
    return torch.where(mass > 0, inv / mass.clamp_min(1e-12), inv), has_turn


def symmetric_swap(view: Tensor, goal: Tensor, label: Tensor, weight: Tensor, draw: Tensor,
                   forward: str = "drop") -> SwappedBatch:
    """Swap ``view`` and ``goal`` where ``draw`` (bool, the Bernoulli(p) outcomes) says so, and relabel.

    Shapes: ``view`` / ``goal`` ``[..., C, H, W]`` (or embeddings ``[..., D]``), ``label`` ``[..., 3]``,
    ``weight`` and ``draw`` ``[...]``. ``forward`` is the rule for forward-only labels (module docstring).
    """
    if forward not in ("drop", "unswapped"):
        raise ValueError(f"forward: expected 'drop' or 'unswapped', got {forward!r}")
    inv, has_turn = inverse_label(label)
    swap = draw.bool() & has_turn if forward == "unswapped" else draw.bool()
    lead = swap.reshape(*swap.shape, *([1] * (view.dim() - swap.dim())))
    new_view = torch.where(lead, goal, view)
    new_goal = torch.where(lead, view, goal)
    new_label = torch.where(swap.unsqueeze(-1), inv, label)
    new_weight = torch.where(swap & ~has_turn, torch.zeros_like(weight), weight)
    return SwappedBatch(new_view, new_goal, new_label, new_weight, swap)


__all__ = ["INVERSE_ACTION", "SwappedBatch", "inverse_label", "symmetric_swap"]
