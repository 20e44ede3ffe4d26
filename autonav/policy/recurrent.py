"""The recurrent policy decoder (SplitNet / Auto-Navigator: projection -> one-layer GRU -> actor, critic).

The visual encoder is *not* part of this module: it receives the encoder's flat feature ``f(o_t)``, so the
frozen perception module of Stages 2-3 can be shared by every policy (and by the supernet's sampled paths)
without being copied or updated.

Input of the GRU at step ``t`` is ``[ELU(W f(o_t)), goal_embedding(g_t), action_embedding(a_{t-1})]``:

* **goal** - a ``goal_dim`` vector. For PointNav use :func:`encode_pointgoal`, which turns the env
  sensor's ``[distance, angle]`` into ``[distance, cos angle, sin angle]`` (the angle wraps at +-pi; its
  cos/sin does not jump there) and a learned ``Linear(goal_dim, goal_embed_dim)`` embeds it, as in
  habitat-baselines' PointNav policy. ``goal_embed_dim=0`` feeds the raw vector instead.
* **previous action** (optional) - a learned ``nn.Embedding(num_actions + 1, action_embed_dim)``; index
  ``num_actions`` means "no previous action". It is used wherever ``mask == 0`` (episode start, whatever
  ``prev_action`` holds there) and wherever ``prev_action == NO_ACTION`` (-1). ``action_embed_dim=0``
  leaves it out: the seed's actor has none, and under behavioural cloning it invites the copycat form of
  causal confusion (expert actions repeat on most steps, so "repeat the last action" scores well on the
  BC loss and fails in closed loop; de Haan et al. 2019). The retrain's default follows its measurement.

One RNN-with-masks design serves rollouts and training (STYLE.md item 3, habitat-baselines'
``RNNStateEncoder``): ``masks[t, n] == 0`` marks the first step of an episode, and the hidden state is
multiplied by the mask before that step. :meth:`RecurrentPolicy.forward_step` handles one step;
:meth:`RecurrentPolicy.forward_sequence` runs ``nn.GRU`` over whole runs of steps between resets (one
cuDNN call per run instead of one Python iteration per step) and equals the step loop exactly.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

NO_ACTION = -1
"""Value of ``prev_action`` meaning "there was no previous action" (mapped to the extra embedding index)."""

POINTGOAL_DIM = 3
"""Size of :func:`encode_pointgoal`'s output, the ``goal_dim`` to use for PointNav."""


def encode_pointgoal(pointgoal: Tensor) -> Tensor:
    """``[..., 2]`` (distance m, angle rad) -> ``[..., 3]`` (distance, cos, sin): continuous at angle +-pi."""
    if pointgoal.shape[-1] != 2:
        raise ValueError(f"pointgoal: expected last dim 2 ([distance, angle]), got shape {tuple(pointgoal.shape)}")
    pointgoal = pointgoal.float()
    dist, angle = pointgoal[..., 0], pointgoal[..., 1]
    return torch.stack([dist, torch.cos(angle), torch.sin(angle)], dim=-1)


class PolicyOutput(NamedTuple):
    """What a forward pass gives: unnormalised action logits, state value, and the next hidden state."""

    logits: Tensor  # [N, A] (step) or [T, N, A] (sequence)
    value: Tensor  # [N] or [T, N]
    hidden: Tensor  # [1, N, H], the state after the last step


class ActResult(NamedTuple):
    """One sampled (or argmax) step for rollouts: what PPO stores in its buffer."""

    action: Tensor  # [N] long
    log_prob: Tensor  # [N]
    value: Tensor  # [N]
    entropy: Tensor  # [N]
    hidden: Tensor  # [1, N, H]


class EvaluateResult(NamedTuple):
    """Log-probabilities, values and entropies of given actions over a ``(T, N)`` sequence (PPO update)."""

    log_prob: Tensor  # [T, N]
    value: Tensor  # [T, N]
    entropy: Tensor  # [T, N]
    hidden: Tensor  # [1, N, H]
    log_probs: Tensor | None = None  # [T, N, A], every action's (for a divergence from another policy)


class ActorCriticMixin:
    """``act`` and ``evaluate_actions`` for any recurrent policy with ``forward_step`` / ``forward_sequence``
    returning :class:`PolicyOutput` (the GRU policy here and the topological navigation module)."""

    def act(
        self,
        features: Tensor,
        goal: Tensor,
        prev_action: Tensor,
        hidden: Tensor,
        masks: Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        temperature: float = 1.0,
    ) -> ActResult:
        """Choose one action per env (sampled with ``generator``, or argmax if ``deterministic``).

        ``temperature`` < 1 samples from ``softmax(logits / temperature)``, sharper than the policy, and 0
        takes the argmax; the returned log-probability and entropy are the policy's own (temperature 1),
        which is what PPO needs.
        """
        logits, value, h = self.forward_step(features, goal, prev_action, hidden, masks)  # type: ignore[attr-defined]
        log_probs = torch.log_softmax(logits, dim=-1)
        if deterministic or temperature == 0:
            action = logits.argmax(dim=-1)
        elif temperature == 1.0:
            action = torch.multinomial(log_probs.exp(), 1, generator=generator).squeeze(-1)
        else:
            tempered = torch.softmax(logits / temperature, dim=-1)
            action = torch.multinomial(tempered, 1, generator=generator).squeeze(-1)
        log_prob = log_probs.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        return ActResult(action, log_prob, value, _entropy(log_probs), h)

    def evaluate_actions(
        self,
        features: Tensor,
        goal: Tensor,
        prev_action: Tensor,
        hidden0: Tensor,
        masks: Tensor,
        actions: Tensor,
    ) -> EvaluateResult:
        """Log-prob, value and entropy of ``actions [T, N]`` replayed from ``hidden0`` (recurrent PPO update)."""
        logits, value, h = self.forward_sequence(features, goal, prev_action, hidden0, masks)  # type: ignore[attr-defined]
        log_probs = torch.log_softmax(logits, dim=-1)
        log_prob = log_probs.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
        return EvaluateResult(log_prob, value, _entropy(log_probs), h, log_probs)


class RecurrentPolicy(ActorCriticMixin, nn.Module):
    """Projection -> one-layer GRU (goal and previous action in its input) -> Categorical actor and critic.

    Args:
        feature_dim: size ``D`` of the encoder's flat feature.
        goal_dim: size ``G`` of the goal vector (:data:`POINTGOAL_DIM` for PointNav).
        num_actions: ``A``; 3 without STOP, 4 with (``autonav.sim.agent.Action``).
        hidden_size: GRU state size ``H`` (also the projection's width).
        goal_embed_dim: width of the goal embedding; 0 feeds the raw goal vector.
        action_embed_dim: width of the previous-action embedding; 0: no previous-action input.
    """

    def __init__(
        self,
        feature_dim: int,
        goal_dim: int,
        num_actions: int,
        hidden_size: int = 256,
        goal_embed_dim: int = 32,
        action_embed_dim: int = 32,
    ) -> None:
        super().__init__()
        for name, value, low in (
            ("feature_dim", feature_dim, 1),
            ("goal_dim", goal_dim, 1),
            ("num_actions", num_actions, 2),
            ("hidden_size", hidden_size, 1),
            ("goal_embed_dim", goal_embed_dim, 0),
            ("action_embed_dim", action_embed_dim, 0),
        ):
            if not isinstance(value, int) or value < low:
                raise ValueError(f"RecurrentPolicy: {name} must be an int >= {low}, got {value!r}")
        self.feature_dim = feature_dim
        self.goal_dim = goal_dim
        self.num_actions = num_actions
        self.hidden_size = hidden_size
        self.action_embed_dim = action_embed_dim

        self.visual_fc = nn.Sequential(nn.Linear(feature_dim, hidden_size), nn.ELU())
        self.goal_embed: nn.Module = nn.Linear(goal_dim, goal_embed_dim) if goal_embed_dim > 0 else nn.Identity()
        self.action_embed: nn.Embedding | None = (
            nn.Embedding(num_actions + 1, action_embed_dim) if action_embed_dim > 0 else None
        )
        rnn_in = hidden_size + (goal_embed_dim if goal_embed_dim > 0 else goal_dim) + action_embed_dim
        self.rnn = nn.GRU(rnn_in, hidden_size, num_layers=1)
        self.actor = nn.Linear(hidden_size, num_actions)
        self.critic = nn.Linear(hidden_size, 1)
        self._init_weights()

    def _init_weights(self) -> None:
        """Orthogonal GRU weights, zero biases; a near-uniform initial policy (actor gain 0.01), as in PPO."""
        for name, param in self.rnn.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(param)
            else:
                nn.init.zeros_(param)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.zeros_(self.actor.bias)
        nn.init.orthogonal_(self.critic.weight, gain=1.0)
        nn.init.zeros_(self.critic.bias)
        lin = self.visual_fc[0]
        assert isinstance(lin, nn.Linear)
        nn.init.orthogonal_(lin.weight, gain=math.sqrt(2.0))
        nn.init.zeros_(lin.bias)

    # ------------------------------------------------------------------ helpers
    def initial_hidden(self, batch_size: int, device: torch.device | str | None = None) -> Tensor:
        """Zero hidden state ``[1, N, H]`` (the GRU state at any episode start)."""
        param = self.actor.weight
        return torch.zeros(1, batch_size, self.hidden_size, device=device or param.device, dtype=param.dtype)

    def _rnn_inputs(self, features: Tensor, goal: Tensor, prev_action: Tensor, masks: Tensor) -> Tensor:
        """GRU inputs for any leading shape ``[..., *]``; episode starts get the "no previous action" index."""
        if features.shape[-1] != self.feature_dim:
            raise ValueError(f"features: expected last dim {self.feature_dim}, got shape {tuple(features.shape)}")
        if goal.shape[-1] != self.goal_dim:
            raise ValueError(f"goal: expected last dim {self.goal_dim}, got shape {tuple(goal.shape)}")
        lead = features.shape[:-1]
        if goal.shape[:-1] != lead or prev_action.shape != lead or masks.shape != lead:
            raise ValueError(
                f"leading shapes differ: features {tuple(lead)}, goal {tuple(goal.shape[:-1])}, "
                f"prev_action {tuple(prev_action.shape)}, masks {tuple(masks.shape)}"
            )
        dtype = self.actor.weight.dtype
        parts = [self.visual_fc(features.to(dtype)), self.goal_embed(goal.to(dtype))]
        if self.action_embed is not None:
            prev = prev_action.long()
            none = torch.full_like(prev, self.num_actions)
            parts.append(self.action_embed(torch.where((masks == 0) | (prev < 0), none, prev)))
        return torch.cat(parts, dim=-1)

    def _heads(self, out: Tensor) -> tuple[Tensor, Tensor]:
        return self.actor(out), self.critic(out).squeeze(-1)

    @staticmethod
    def _check_hidden(hidden: Tensor, n: int, size: int) -> None:
        if hidden.shape != (1, n, size):
            raise ValueError(f"hidden: expected shape (1, {n}, {size}), got {tuple(hidden.shape)}")

    # ------------------------------------------------------------------ forward paths
    def forward_step(
        self, features: Tensor, goal: Tensor, prev_action: Tensor, hidden: Tensor, masks: Tensor
    ) -> PolicyOutput:
        """One step for ``N`` envs: features ``[N, D]``, goal ``[N, G]``, prev_action ``[N]``, hidden
        ``[1, N, H]``, masks ``[N]`` (0 = first step of an episode) -> logits ``[N, A]``, value ``[N]``."""
        n = features.shape[0]
        self._check_hidden(hidden, n, self.hidden_size)
        x = self._rnn_inputs(features, goal, prev_action, masks)
        h = hidden * masks.to(hidden.dtype).view(1, n, 1)
        out, h = self.rnn(x.unsqueeze(0), h)
        logits, value = self._heads(out.squeeze(0))
        return PolicyOutput(logits, value, h)

    def forward_sequence(
        self, features: Tensor, goal: Tensor, prev_action: Tensor, hidden0: Tensor, masks: Tensor
    ) -> PolicyOutput:
        """``T`` steps for ``N`` envs (time-major ``[T, N, ...]``), equal to ``T`` calls of :meth:`forward_step`.

        The sequence is split at every ``t > 0`` where any env starts an episode; inside a run no mask is
        zero, so one ``nn.GRU`` call covers it. The mask at a run's first step zeroes the hidden state of
        the envs that start there (the others carry on unchanged, as ``h * 1 = h``).
        """
        if features.dim() != 3:
            raise ValueError(f"features: expected [T, N, D], got shape {tuple(features.shape)}")
        t_len, n = features.shape[:2]
        self._check_hidden(hidden0, n, self.hidden_size)
        x = self._rnn_inputs(features, goal, prev_action, masks)
        m = masks.to(hidden0.dtype)
        # One host sync to find the run boundaries, instead of one per step.
        starts = ((m[1:] == 0).any(dim=1).nonzero().squeeze(-1) + 1).tolist()
        bounds = [0, *starts, t_len]
        outs = []
        h = hidden0
        for begin, end in zip(bounds[:-1], bounds[1:]):
            h = h * m[begin].view(1, n, 1)
            out, h = self.rnn(x[begin:end], h)
            outs.append(out)
        out = torch.cat(outs, dim=0)
        logits, value = self._heads(out)
        return PolicyOutput(logits, value, h)

    def forward(  # noqa: D102 - nn.Module entry point: the sequence path
        self, features: Tensor, goal: Tensor, prev_action: Tensor, hidden0: Tensor, masks: Tensor
    ) -> PolicyOutput:
        return self.forward_sequence(features, goal, prev_action, hidden0, masks)


def _entropy(log_probs: Tensor) -> Tensor:
    """Categorical entropy from log-probabilities; ``entr`` counts ``0 * log 0`` as 0."""
    return torch.special.entr(log_probs.exp()).sum(dim=-1)
