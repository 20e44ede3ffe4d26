"""The navigation module of the topological-memory agent (topological seed Sec. 3.2, TM-Eq. 2-6; supplement's
F_dec1 / F_dec2).

Per step the policy gets the current visual feature ``s_t = F_vis(o_t)`` and a *context* vector holding
the goal's visual feature ``s_goal``, the goal's localisation embedding ``e_goal`` and the packed graph
memory (:func:`TopologicalPolicy.pack_context`). Then:

* **Encoder** (TM-Eq. 3): each node ``[V_i; e_goal]`` -> FC -> ``K`` graph convolutions
  ``ReLU(A~ H W)`` (TM-Eq. 2) with the normalised adjacency of :func:`normalized_adjacency`, giving ``M``.
* **Decoders** (TM-Eq. 4-5): ``F_dec1`` queries ``M`` (plus a sinusoidal encoding of each node's visit time)
  with ``s_t`` and ``F_dec2`` with ``s_goal``: multi-head attention over the valid nodes,
  ``C = LayerNorm(M' + q)``, ``C = FC(C)``; they give the contexts ``c_t`` and ``c_goal``.
* **Actor** (TM-Eq. 6): ``v = FC(ReLU(FC([c_t, c_goal, s_t, s_goal])))`` -> one-layer GRU (the seed uses an
  LSTM; a GRU keeps the ``[1, N, H]`` hidden state of :mod:`autonav.policy.recurrent`, so the PPO
  rollout and update code drive this policy unchanged) -> actor and critic.

``use_memory=False`` is the memory-less baseline (seed Table 1 "LSTM"): ``v`` from ``[s_t, s_goal]``.

**Why the memory rides in ``goals``.** PPO's rollout stores ``(features, goals)`` per step and replays only
the policy in its update; packing the graph into the goal vector lets the update see exactly the memory
the rollout saw, with no change to :mod:`autonav.rl`. The memory itself is built outside the policy
(:class:`autonav.topological.memory.GraphMemory`) and is not differentiable.

The previous action (``prev_action``, :data:`~autonav.policy.NO_ACTION` or a masked step = none) enters the
recurrent cell through a small embedding unless ``prev_action_dim = 0``; the seed's actor has no such
input, SplitNet's and habitat's recurrent policies do (:class:`NavigationConfig` says why we keep it).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from autonav.config import ConfigValueError, bounded, check_bounds
from autonav.policy.recurrent import ActorCriticMixin, PolicyOutput
from autonav.topological.memory import MemorySnapshot, normalized_adjacency, packed_size


@dataclass
class NavigationConfig:
    """Widths of the navigation module; loads from YAML via ``autonav.config.from_dict``."""

    hidden_dim: int = bounded(128, ge=1, integer=True)
    """d_m: width of the GCN layers and of the attention (the seed uses 512)."""
    gcn_layers: int = bounded(3, ge=1, integer=True)
    """K: graph convolutions in the memory encoder."""
    heads: int = bounded(4, ge=1, integer=True)
    """J: attention heads of each decoder (must divide ``hidden_dim``)."""
    actor_dim: int = bounded(256, ge=1, integer=True)
    """Width of the actor's FC-ReLU-FC input block."""
    hidden_size: int = bounded(256, ge=1, integer=True)
    """State size of the recurrent cell."""
    use_memory: bool = True
    """False: the memory-less baseline (seed Table 1 "LSTM"), whose context holds no memory."""
    max_time: int = bounded(1000, ge=1, integer=True)
    """Rows of the sinusoidal visit-time table; later visit times use the last row."""
    prev_action_dim: int = bounded(16, ge=0, integer=True)
    """Width of a learned embedding of the previous action fed to the recurrent cell beside ``v`` (0: none,
    the seed's actor). On by default: expert actions repeat (64% of demonstration steps), and in our
    data-starved imitation the previous action is the cheapest cue, as in SplitNet's and habitat's policies."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.hidden_dim % self.heads != 0:
            raise ConfigValueError("heads", f"expected a divisor of hidden_dim ({self.hidden_dim}), got {self.heads}")


def sinusoidal_table(length: int, dim: int) -> Tensor:
    """Transformer positional encoding ``[length, dim]`` (Vaswani et al. 2017), here indexed by visit time."""
    position = torch.arange(length, dtype=torch.float64).unsqueeze(1)
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float64) * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim, dtype=torch.float64)
    table[:, 0::2] = torch.sin(position * freq)
    table[:, 1::2] = torch.cos(position * freq)[:, : dim // 2]
    return table.float()


class MemoryEncoder(nn.Module):
    """TM-Eq. 3: ``GCN^K(FC([V; e_goal]), A)``, each layer ``ReLU(A~ H W)`` (TM-Eq. 2); empty slots stay zero."""

    def __init__(self, embed_dim: int, hidden_dim: int, num_layers: int) -> None:
        super().__init__()
        self.input_fc = nn.Linear(2 * embed_dim, hidden_dim)
        self.layers = nn.ModuleList(nn.Linear(hidden_dim, hidden_dim, bias=False) for _ in range(num_layers))
        # Unit-scale node states, so that the attention's output is on the scale of its query in TM-Eq. 5's
        # residual: without it the GCN output of unit-norm embeddings was ~100x smaller than the projected
        # F_vis feature, LayerNorm(M' + q) ignored the memory and imitation learned to ignore c_t.
        self.norm = nn.LayerNorm(hidden_dim)

    def forward(self, nodes: Tensor, goal_embedding: Tensor, adjacency: Tensor, valid: Tensor) -> Tensor:
        """``nodes [B, N, d]``, ``goal_embedding [B, d]``, ``adjacency [B, N, N]``, ``valid [B, N]`` -> ``[B, N, d_m]``."""
        goal = goal_embedding.unsqueeze(1).expand(-1, nodes.shape[1], -1)
        h = self.input_fc(torch.cat([nodes, goal], dim=-1))
        a_norm = normalized_adjacency(adjacency, valid).to(h.dtype)
        # A~ has zero rows and columns for empty slots, so no layer reads from or writes to them.
        h = h * valid.unsqueeze(-1).to(h.dtype)
        for layer in self.layers:
            h = torch.relu(a_norm @ layer(h))
        return self.norm(h) * valid.unsqueeze(-1).to(h.dtype)


class MemoryDecoder(nn.Module):
    """TM-Eq. 4-5: attention of a visual query over the encoded memory, ``C = FC(LayerNorm(M' + q))``.

    Rows without any valid node get a zero context; their attention is run unmasked (on zeros) only so
    that no softmax over an all-masked row produces NaN values or gradients.
    """

    def __init__(self, feature_dim: int, hidden_dim: int, heads: int) -> None:
        super().__init__()
        self.query = nn.Linear(feature_dim, hidden_dim)
        self.attention = nn.MultiheadAttention(hidden_dim, heads, batch_first=True)
        self.norm = nn.LayerNorm(hidden_dim)
        self.out = nn.Linear(hidden_dim, hidden_dim)

    def forward(self, query_feature: Tensor, memory: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        """``query_feature [B, D]``, ``memory [B, N, d_m]``, ``valid [B, N]`` -> context ``[B, d_m]`` and the
        head-averaged attention weights ``[B, N]`` (zero on empty slots and on empty memories)."""
        any_valid = valid.any(dim=1)
        padding = ~valid & any_valid.unsqueeze(1)
        keys = memory * valid.unsqueeze(-1).to(memory.dtype)
        q = self.query(query_feature).unsqueeze(1)
        attended, weights = self.attention(q, keys, keys, key_padding_mask=padding, need_weights=True)
        context = self.out(self.norm(attended.squeeze(1) + q.squeeze(1)))
        keep = any_valid.unsqueeze(-1).to(context.dtype)
        return context * keep, weights.squeeze(1) * keep


class TopologicalPolicy(ActorCriticMixin, nn.Module):
    """Graph-memory encoder, two attention decoders and a recurrent actor-critic (module doc).

    Same call signatures and return types as :class:`autonav.policy.recurrent.RecurrentPolicy`, with
    ``goals`` the context vector of :meth:`pack_context` (size :attr:`context_dim`).

    Args:
        feature_dim: ``D``, size of the F_vis features ``s_t`` and ``s_goal``.
        embed_dim: ``d``, size of the localisation embeddings of memory nodes and of ``e_goal``.
        capacity: ``N``, node slots of the memory (:meth:`MemoryConfig.capacity`).
        num_actions: ``A``.
        config: widths (:class:`NavigationConfig`).
    """

    def __init__(
        self, feature_dim: int, embed_dim: int, capacity: int, num_actions: int, config: NavigationConfig
    ) -> None:
        super().__init__()
        for name, value, low in (
            ("feature_dim", feature_dim, 1),
            ("embed_dim", embed_dim, 1 if config.use_memory else 0),  # the memory-less agent has no F_CNN
            ("capacity", capacity, 1),
            ("num_actions", num_actions, 2),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"TopologicalPolicy: {name} must be an int >= {low}, got {value!r}")
        self.feature_dim = feature_dim
        self.embed_dim = embed_dim
        self.capacity = capacity
        self.num_actions = num_actions
        self.config = config
        self.hidden_size = config.hidden_size
        d_m = config.hidden_dim

        if config.use_memory:
            self.encoder = MemoryEncoder(embed_dim, d_m, config.gcn_layers)
            self.dec_current = MemoryDecoder(feature_dim, d_m, config.heads)  # F_dec1
            self.dec_goal = MemoryDecoder(feature_dim, d_m, config.heads)  # F_dec2
            self.register_buffer("time_table", sinusoidal_table(config.max_time, d_m), persistent=False)
            actor_in = 2 * d_m + 2 * feature_dim
        else:
            actor_in = 2 * feature_dim
        self.actor_fc = nn.Sequential(
            nn.Linear(actor_in, config.actor_dim), nn.ReLU(), nn.Linear(config.actor_dim, config.actor_dim)
        )
        self.action_embedding = (nn.Embedding(num_actions + 1, config.prev_action_dim)
                                 if config.prev_action_dim else None)
        self.rnn = nn.GRU(config.actor_dim + config.prev_action_dim, config.hidden_size, num_layers=1)
        self.actor = nn.Linear(config.hidden_size, num_actions)
        self.critic = nn.Linear(config.hidden_size, 1)
        self._init_weights()

    def _init_weights(self) -> None:
        """As :class:`RecurrentPolicy`: orthogonal GRU, zero biases, near-uniform initial policy (gain 0.01)."""
        for name, param in self.rnn.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(param)
            else:
                nn.init.zeros_(param)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.zeros_(self.actor.bias)
        nn.init.orthogonal_(self.critic.weight, gain=1.0)
        nn.init.zeros_(self.critic.bias)

    # ------------------------------------------------------------------ context vector
    @property
    def context_dim(self) -> int:
        """``G``: size of the ``goals`` input, ``D + d`` plus the packed memory when ``use_memory``."""
        size = self.feature_dim + self.embed_dim
        if self.config.use_memory:
            size += packed_size(self.capacity, self.embed_dim)
        return size

    def pack_context(
        self, goal_feature: Tensor, goal_embedding: Tensor, snapshot: MemorySnapshot | None
    ) -> Tensor:
        """The ``goals`` input ``[B, G]``: ``[s_goal, e_goal, snapshot.pack()]`` (no snapshot without memory)."""
        if goal_feature.shape[-1] != self.feature_dim:
            raise ValueError(f"goal_feature: expected last dim {self.feature_dim}, got {tuple(goal_feature.shape)}")
        if goal_embedding.shape[-1] != self.embed_dim:
            raise ValueError(f"goal_embedding: expected last dim {self.embed_dim}, got {tuple(goal_embedding.shape)}")
        dtype = goal_feature.dtype
        parts = [goal_feature, goal_embedding.to(dtype)]
        if self.config.use_memory:
            if snapshot is None:
                raise ValueError("snapshot: required when config.use_memory is True")
            if snapshot.capacity != self.capacity or snapshot.embed_dim != self.embed_dim:
                raise ValueError(
                    f"snapshot: expected capacity {self.capacity} and embed_dim {self.embed_dim}, "
                    f"got {snapshot.capacity} and {snapshot.embed_dim}"
                )
            parts.append(snapshot.pack().to(device=goal_feature.device, dtype=dtype))
        return torch.cat(parts, dim=-1)

    def _unpack_context(self, goals: Tensor) -> tuple[Tensor, Tensor, MemorySnapshot | None]:
        """``goals [B, G]`` -> ``s_goal [B, D]``, ``e_goal [B, d]`` and the memory (None without memory)."""
        if goals.shape[-1] != self.context_dim:
            raise ValueError(f"goals: expected last dim {self.context_dim}, got shape {tuple(goals.shape)}")
        d_feat, d_emb = self.feature_dim, self.embed_dim
        goal_feature = goals[..., :d_feat]
        goal_embedding = goals[..., d_feat : d_feat + d_emb]
        snapshot = None
        if self.config.use_memory:
            snapshot = MemorySnapshot.unpack(goals[..., d_feat + d_emb :], self.capacity, self.embed_dim)
        return goal_feature, goal_embedding, snapshot

    # ------------------------------------------------------------------ memory part
    def _contexts(self, features: Tensor, goals: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Actor input ``v [B, actor_dim]`` and the F_dec1 / F_dec2 attention ``[B, N]`` (empty without memory)."""
        dtype = self.actor.weight.dtype
        features = features.to(dtype)
        goal_feature, goal_embedding, snapshot = self._unpack_context(goals.to(dtype))
        if snapshot is None:
            empty = features.new_zeros(features.shape[0], 0)
            return self.actor_fc(torch.cat([features, goal_feature], dim=-1)), empty, empty
        valid = snapshot.valid
        memory = self.encoder(snapshot.embeddings, goal_embedding, snapshot.adjacency, valid)
        times = snapshot.visit_time.clamp(0, self.config.max_time - 1)
        memory = memory + self.time_table[times].to(dtype)  # visit-time encoding (Sec. 3.2.2)
        c_t, w_t = self.dec_current(features, memory, valid)
        c_goal, w_goal = self.dec_goal(goal_feature, memory, valid)
        v = self.actor_fc(torch.cat([c_t, c_goal, features, goal_feature], dim=-1))
        return v, w_t, w_goal

    def attention_weights(self, features: Tensor, goals: Tensor) -> tuple[Tensor, Tensor]:
        """Head-averaged attention of F_dec1 (query ``s_t``) and F_dec2 (query ``s_goal``) over the nodes,
        each ``[N, capacity]`` and zero on empty slots: for drawing the graph as in the supplement's Fig. 2."""
        if not self.config.use_memory:
            raise ValueError("attention_weights: the memory-less policy (use_memory False) has no attention")
        _, w_t, w_goal = self._contexts(features, goals)
        return w_t, w_goal

    # ------------------------------------------------------------------ helpers
    def initial_hidden(self, batch_size: int, device: torch.device | str | None = None) -> Tensor:
        """Zero hidden state ``[1, N, H]`` (the GRU state at any episode start)."""
        param = self.actor.weight
        return torch.zeros(1, batch_size, self.hidden_size, device=device or param.device, dtype=param.dtype)

    def _check_inputs(self, features: Tensor, goals: Tensor, prev_action: Tensor, masks: Tensor) -> None:
        if features.shape[-1] != self.feature_dim:
            raise ValueError(f"features: expected last dim {self.feature_dim}, got shape {tuple(features.shape)}")
        lead = features.shape[:-1]
        if goals.shape[:-1] != lead or prev_action.shape != lead or masks.shape != lead:
            raise ValueError(
                f"leading shapes differ: features {tuple(lead)}, goals {tuple(goals.shape[:-1])}, "
                f"prev_action {tuple(prev_action.shape)}, masks {tuple(masks.shape)}"
            )

    def _check_hidden(self, hidden: Tensor, n: int) -> None:
        if hidden.shape != (1, n, self.hidden_size):
            raise ValueError(f"hidden: expected shape (1, {n}, {self.hidden_size}), got {tuple(hidden.shape)}")

    def _with_prev_action(self, v: Tensor, prev_action: Tensor, masks: Tensor) -> Tensor:
        """``v`` with the previous action's embedding appended (index ``num_actions`` at episode starts)."""
        if self.action_embedding is None:
            return v
        prev = prev_action.long().to(v.device)
        none = (masks.to(v.device) == 0) | (prev < 0)
        prev = torch.where(none, torch.full_like(prev, self.num_actions), prev)
        return torch.cat([v, self.action_embedding(prev).to(v.dtype)], dim=-1)

    def _heads(self, out: Tensor) -> tuple[Tensor, Tensor]:
        return self.actor(out), self.critic(out).squeeze(-1)

    # ------------------------------------------------------------------ forward paths
    def forward_step(
        self, features: Tensor, goals: Tensor, prev_action: Tensor, hidden: Tensor, masks: Tensor
    ) -> PolicyOutput:
        """One step for ``N`` envs: features ``[N, D]``, goals ``[N, G]``, prev_action ``[N]``,
        hidden ``[1, N, H]``, masks ``[N]`` (0 = first step of an episode) -> logits ``[N, A]``, value ``[N]``."""
        self._check_inputs(features, goals, prev_action, masks)
        n = features.shape[0]
        self._check_hidden(hidden, n)
        v, _, _ = self._contexts(features, goals)
        v = self._with_prev_action(v, prev_action, masks)
        h = hidden * masks.to(hidden.dtype).view(1, n, 1)
        out, h = self.rnn(v.unsqueeze(0), h)
        logits, value = self._heads(out.squeeze(0))
        return PolicyOutput(logits, value, h)

    def forward_sequence(
        self, features: Tensor, goals: Tensor, prev_action: Tensor, hidden0: Tensor, masks: Tensor
    ) -> PolicyOutput:
        """``T`` steps for ``N`` envs (``[T, N, ...]``), equal to ``T`` calls of :meth:`forward_step`.

        The memory part has no recurrence, so it runs once over all ``T * N`` steps; the GRU then runs over
        the runs of steps between episode starts, as in :meth:`RecurrentPolicy.forward_sequence`. The
        logits ``[T, N, A]`` feed :func:`autonav.policy.bc.bc_loss` directly.
        """
        if features.dim() != 3:
            raise ValueError(f"features: expected [T, N, D], got shape {tuple(features.shape)}")
        self._check_inputs(features, goals, prev_action, masks)
        t_len, n = features.shape[:2]
        self._check_hidden(hidden0, n)
        v, _, _ = self._contexts(features.reshape(t_len * n, -1), goals.reshape(t_len * n, -1))
        x = self._with_prev_action(v.reshape(t_len, n, -1), prev_action, masks)
        m = masks.to(hidden0.dtype)
        starts = ((m[1:] == 0).any(dim=1).nonzero().squeeze(-1) + 1).tolist()
        bounds = [0, *starts, t_len]
        outs = []
        h = hidden0
        for begin, end in itertools.pairwise(bounds):
            h = h * m[begin].view(1, n, 1)
            out, h = self.rnn(x[begin:end], h)
            outs.append(out)
        logits, value = self._heads(torch.cat(outs, dim=0))
        return PolicyOutput(logits, value, h)

    def forward(
        self, features: Tensor, goals: Tensor, prev_action: Tensor, hidden0: Tensor, masks: Tensor
    ) -> PolicyOutput:
        """``nn.Module`` entry point: the sequence path."""
        return self.forward_sequence(features, goals, prev_action, hidden0, masks)
