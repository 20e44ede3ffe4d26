"""Generalised advantage estimation (Schulman et al. 2016) over a ``(T, N)`` rollout with episode masks.

Masks use the policy's convention (:mod:`autonav.policy.recurrent`): ``masks[t, n] == 0`` when step ``t``
is the *first* step of an episode. Transition ``t`` therefore continues into step ``t + 1`` iff
``masks[t + 1] == 1`` (``last_mask`` for the step after the rollout), and the same tensor that resets the
GRU cuts the bootstrap, so the two can never disagree.

A time-limit truncation is not a terminal state: the return should continue with the value of the state
the agent was cut off in. The rollout stores that value as ``bootstrap[t, n] = V(terminal observation)``
(0 where step ``t`` did not end in truncation) and it enters as ``r_t + gamma * bootstrap_t`` - SB3's
``collect_rollouts`` does the same on ``TimeLimit.truncated``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor


class GAEResult(NamedTuple):
    """Advantages ``A_t`` and the value targets ``A_t + V(s_t)`` (both ``[T, N]``)."""

    advantages: Tensor
    returns: Tensor


def compute_gae(
    rewards: Tensor,
    values: Tensor,
    masks: Tensor,
    last_value: Tensor,
    last_mask: Tensor,
    gamma: float,
    gae_lambda: float,
    bootstrap: Tensor | None = None,
) -> GAEResult:
    """GAE in a reverse loop, the masks cutting both the bootstrap and the recursion at episode ends:
    ``delta_t = r_t + gamma V_{t+1} m_{t+1} - V_t`` and ``A_t = delta_t + gamma lambda m_{t+1} A_{t+1}``.

    ``rewards``, ``values``, ``masks`` and ``bootstrap`` are ``[T, N]``; ``last_value`` / ``last_mask`` ``[N]``
    are the value and mask of the step right after the rollout.
    """
    if values.shape != rewards.shape or masks.shape != rewards.shape:
        raise ValueError(
            f"rewards {tuple(rewards.shape)}, values {tuple(values.shape)}, masks {tuple(masks.shape)}: "
            "expected the same [T, N] shape"
        )
    if last_value.shape != rewards.shape[1:] or last_mask.shape != rewards.shape[1:]:
        raise ValueError(f"last_value / last_mask: expected shape {tuple(rewards.shape[1:])}")
    if bootstrap is not None:
        if bootstrap.shape != rewards.shape:
            raise ValueError(f"bootstrap: expected shape {tuple(rewards.shape)}, got {tuple(bootstrap.shape)}")
        rewards = rewards + gamma * bootstrap
    masks = masks.to(values.dtype)
    advantages = torch.zeros_like(values)
    next_advantage = torch.zeros_like(last_value)
    for t in reversed(range(rewards.shape[0])):
        if t == rewards.shape[0] - 1:
            next_value, next_mask = last_value, last_mask.to(values.dtype)
        else:
            next_value, next_mask = values[t + 1], masks[t + 1]
        delta = rewards[t] + gamma * next_value * next_mask - values[t]
        next_advantage = delta + gamma * gae_lambda * next_mask * next_advantage
        advantages[t] = next_advantage
    return GAEResult(advantages, advantages + values)


__all__ = ["GAEResult", "compute_gae"]
