"""The online topological graph memory (topological seed Sec. 3.1, TM-Eq. 1; supplement Table 3 eviction).

The memory holds, per environment, up to ``capacity`` nodes: each node is a localisation embedding ``e``
(from F_CNN / F_Loc's encoder), the step at which the agent last stood at it, and undirected edges to the
nodes visited just before or after it. Every step the new embedding ``e_t`` is compared with the stored
nodes by a similarity probability (F_Loc): if the best node is *close* (TM-Eq. 1, ``sim > threshold``), the
agent is localised there and the node takes ``e_t`` and the current time; otherwise ``e_t`` becomes a new
node. An edge joins the previously localised node and the current one. When every slot is taken, the node
visited longest ago is evicted to make room (supplement, Table 3: "we erase the oldest node").

**Fixed-size, batched state.** All ``B`` environments share tensors of shape ``[B, N, ...]`` with a
``valid`` mask, so one :meth:`GraphMemory.update` call serves a whole vector env and the state can be
packed into one flat float vector per env (:meth:`MemorySnapshot.pack`) that travels through the PPO
rollout buffer as part of the policy's "goal" input.

The memory is not differentiable: F_Loc is frozen during navigation training (seed Sec. 3.3), so
:meth:`GraphMemory.update` runs under ``no_grad`` and stores detached embeddings.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from autonav.config import bounded, check_bounds

Similarity = Callable[[Tensor, Tensor], Tensor]
"""``similarity(nodes [B, N, d], e_t [B, d]) -> [B, N]`` probabilities in [0, 1] (F_Loc)."""


@dataclass
class MemoryConfig:
    """Size and localisation threshold of the graph memory; loads from YAML via ``autonav.config.from_dict``."""

    max_nodes: int | None = bounded(100, ge=1, integer=True)
    """Most nodes kept per episode; the oldest is evicted beyond it. None: unbounded (see :meth:`capacity`)."""
    threshold: float = bounded(0.75, gt=0.0, lt=1.0)
    """epsilon of TM-Eq. 1: a node is "close" when F_Loc's similarity probability exceeds it."""

    def __post_init__(self) -> None:
        check_bounds(self)

    def capacity(self, max_episode_steps: int) -> int:
        """Slots to allocate: ``max_nodes``, or enough that nothing is ever evicted when unbounded.

        An episode of ``max_episode_steps`` actions shows ``max_episode_steps + 1`` observations and each
        adds at most one node, so that many slots make the bounded memory equal to an unbounded one.
        """
        if self.max_nodes is not None:
            return self.max_nodes
        if max_episode_steps < 0:
            raise ValueError(f"max_episode_steps: expected >= 0, got {max_episode_steps}")
        return max_episode_steps + 1


class MemoryUpdate(NamedTuple):
    """What one :meth:`GraphMemory.update` did in each env."""

    localized: Tensor  # [B] long: the node the agent is now localised at
    added: Tensor  # [B] bool: a new node was created (always at an episode's first update)
    evicted: Tensor  # [B] long: slot of the node evicted to make room, -1 if none


def packed_size(capacity: int, embed_dim: int) -> int:
    """Length ``P`` of :meth:`MemorySnapshot.pack`'s vector: embeddings, strict upper triangle of the
    adjacency (it is symmetric without self-loops), visit times, valid flags, current node and time."""
    n = capacity
    return n * embed_dim + n * (n - 1) // 2 + 2 * n + 2


@dataclass(frozen=True)
class MemorySnapshot:
    """A copy of the memory state, with leading dims ``[...]`` (``[B]`` when taken from :class:`GraphMemory`)."""

    embeddings: Tensor  # [..., N, d] float
    adjacency: Tensor  # [..., N, N] bool, symmetric, no self-loops
    visit_time: Tensor  # [..., N] long
    valid: Tensor  # [..., N] bool
    current: Tensor  # [...] long, -1 before the first update
    time: Tensor  # [...] long

    @property
    def capacity(self) -> int:
        return int(self.valid.shape[-1])

    @property
    def embed_dim(self) -> int:
        return int(self.embeddings.shape[-1])

    packed_size = staticmethod(packed_size)

    def pack(self) -> Tensor:
        """One flat float vector ``[..., P]`` per env (bools as 0/1; times exact below 2**24 in float32)."""
        n, d = self.capacity, self.embed_dim
        lead = self.valid.shape[:-1]
        dtype = self.embeddings.dtype
        rows, cols = torch.triu_indices(n, n, offset=1, device=self.adjacency.device)
        parts = [
            self.embeddings.reshape(*lead, n * d),
            self.adjacency[..., rows, cols].to(dtype),
            self.visit_time.to(dtype),
            self.valid.to(dtype),
            self.current.to(dtype).unsqueeze(-1),
            self.time.to(dtype).unsqueeze(-1),
        ]
        return torch.cat(parts, dim=-1)

    @classmethod
    def unpack(cls, flat: Tensor, capacity: int, embed_dim: int) -> MemorySnapshot:
        """Inverse of :meth:`pack` for any leading dims ``[..., P]``; restores bool and long dtypes."""
        n, d = capacity, embed_dim
        size = packed_size(n, d)
        if flat.shape[-1] != size:
            raise ValueError(
                f"packed memory: expected last dim {size} (capacity {n}, embed_dim {d}), got {tuple(flat.shape)}"
            )
        lead = flat.shape[:-1]
        num_edges = n * (n - 1) // 2
        emb, edges, visit, valid, current, time = torch.split(flat, [n * d, num_edges, n, n, 1, 1], dim=-1)
        rows, cols = torch.triu_indices(n, n, offset=1, device=flat.device)
        adjacency = torch.zeros(*lead, n, n, dtype=torch.bool, device=flat.device)
        upper = edges > 0.5
        adjacency[..., rows, cols] = upper
        adjacency[..., cols, rows] = upper
        return cls(
            embeddings=emb.reshape(*lead, n, d),
            adjacency=adjacency,
            visit_time=visit.round().long(),
            valid=valid > 0.5,
            current=current.squeeze(-1).round().long(),
            time=time.squeeze(-1).round().long(),
        )


def normalized_adjacency(adjacency: Tensor, valid: Tensor) -> Tensor:
    """``D^-1/2 (A + I) D^-1/2`` restricted to valid nodes (TM-Eq. 2's A~, Kipf & Welling 2017), ``[..., N, N]``.

    Edges touching an invalid node are ignored and invalid nodes get no self-loop, so their rows and
    columns are all zero: a GCN layer then neither reads from nor writes to empty slots.
    """
    n = adjacency.shape[-1]
    if adjacency.shape[-2] != n or valid.shape != adjacency.shape[:-1]:
        raise ValueError(
            f"normalized_adjacency: expected adjacency [..., N, N] and valid [..., N], "
            f"got {tuple(adjacency.shape)} and {tuple(valid.shape)}"
        )
    dtype = adjacency.dtype if adjacency.is_floating_point() else torch.get_default_dtype()
    v = valid.to(dtype)
    eye = torch.eye(n, dtype=dtype, device=adjacency.device)
    a_hat = adjacency.to(dtype) * (1.0 - eye) * v.unsqueeze(-1) * v.unsqueeze(-2) + eye * v.unsqueeze(-1)
    degree = a_hat.sum(dim=-1)
    inv_sqrt = torch.where(degree > 0, degree.clamp(min=1e-12).rsqrt(), torch.zeros_like(degree))
    return inv_sqrt.unsqueeze(-1) * a_hat * inv_sqrt.unsqueeze(-2)


class GraphMemory:
    """The graph memories of ``num_envs`` environments, updated together once per step.

    Args:
        num_envs: ``B``.
        capacity: ``N`` slots per env (:meth:`MemoryConfig.capacity`).
        embed_dim: ``d``, size of the localisation embedding.
        threshold: epsilon of TM-Eq. 1.
        device: where the state lives.
        dtype: float type of the stored embeddings.
    """

    def __init__(
        self,
        num_envs: int,
        capacity: int,
        embed_dim: int,
        threshold: float,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        for name, value in (("num_envs", num_envs), ("capacity", capacity), ("embed_dim", embed_dim)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"GraphMemory: {name} must be an int >= 1, got {value!r}")
        if not 0.0 < float(threshold) < 1.0:
            raise ValueError(f"GraphMemory: threshold must be in (0, 1), got {threshold!r}")
        self.num_envs = num_envs
        self.capacity = capacity
        self.embed_dim = embed_dim
        self.threshold = float(threshold)
        b, n = num_envs, capacity
        self.embeddings = torch.zeros(b, n, embed_dim, dtype=dtype, device=device)
        self.adjacency = torch.zeros(b, n, n, dtype=torch.bool, device=device)
        self.visit_time = torch.zeros(b, n, dtype=torch.long, device=device)
        self.valid = torch.zeros(b, n, dtype=torch.bool, device=device)
        self.current = torch.full((b,), -1, dtype=torch.long, device=device)
        self.time = torch.zeros(b, dtype=torch.long, device=device)

    @property
    def device(self) -> torch.device:
        return self.embeddings.device

    def _env_mask(self, envs: Tensor) -> Tensor:
        """A bool ``[B]`` mask from a bool mask or an index tensor."""
        envs = torch.as_tensor(envs, device=self.device)
        if envs.dtype == torch.bool:
            if envs.shape != (self.num_envs,):
                raise ValueError(f"envs: expected a bool mask of shape ({self.num_envs},), got {tuple(envs.shape)}")
            return envs
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[envs.long().reshape(-1)] = True
        return mask

    def reset(self, envs: Tensor) -> None:
        """Empty the memory of the chosen envs (bool mask ``[B]`` or indices), e.g. at their episode start."""
        mask = self._env_mask(envs)
        self.embeddings[mask] = 0.0
        self.adjacency[mask] = False
        self.visit_time[mask] = 0
        self.valid[mask] = False
        self.current[mask] = -1
        self.time[mask] = 0

    @torch.no_grad()
    def update(self, e_t: Tensor, similarity: Similarity) -> MemoryUpdate:
        """Localise every env's new embedding ``e_t [B, d]`` in its graph, adding or replacing a node (TM-Eq. 1).

        Per env: an empty memory stores ``e_t`` in slot 0. Otherwise the best valid node by ``similarity``
        is taken if its probability exceeds the threshold (its embedding becomes ``e_t``, its visit time the
        current time); if none does, ``e_t`` goes to the first free slot, or to the slot of the node with
        the smallest visit time (lowest index among ties), whose edges are removed first. An edge joins the
        previous node and the new current one unless they are the same slot. Finally ``time += 1``.
        """
        b, n = self.num_envs, self.capacity
        if e_t.shape != (b, self.embed_dim):
            raise ValueError(f"e_t: expected shape ({b}, {self.embed_dim}), got {tuple(e_t.shape)}")
        e_t = e_t.detach().to(device=self.device, dtype=self.embeddings.dtype)
        envs = torch.arange(b, device=self.device)
        empty = ~self.valid.any(dim=1)

        sim = similarity(self.embeddings, e_t)
        if sim.shape != (b, n):
            raise ValueError(f"similarity: expected output shape ({b}, {n}), got {tuple(sim.shape)}")
        sim = torch.where(self.valid, sim.to(self.embeddings.dtype), torch.full_like(self.embeddings[..., 0], -1.0))
        best_sim, best = sim.max(dim=1)
        localize = ~empty & (best_sim > self.threshold)

        # Where a new node goes: the first free slot, else the oldest node's slot (argmin takes the first
        # minimum, i.e. the lowest index among equal visit times).
        free = ~self.valid
        has_free = free.any(dim=1)
        first_free = free.to(torch.uint8).argmax(dim=1)
        oldest = self.visit_time.argmin(dim=1)
        new_slot = torch.where(has_free, first_free, oldest)
        evict = ~localize & ~has_free
        target = torch.where(localize, best, new_slot)

        if bool(evict.any()):
            gone = torch.zeros(b, n, dtype=torch.bool, device=self.device)
            gone[envs[evict], oldest[evict]] = True
            self.adjacency &= ~(gone.unsqueeze(2) | gone.unsqueeze(1))

        self.embeddings[envs, target] = e_t
        self.visit_time[envs, target] = self.time
        self.valid[envs, target] = True

        # An evicted previous node has the target's slot, so ``prev != target`` also skips that case.
        prev = self.current
        link = ~empty & (prev >= 0) & (prev != target)
        if bool(link.any()):
            rows, p, q = envs[link], prev[link], target[link]
            self.adjacency[rows, p, q] = True
            self.adjacency[rows, q, p] = True

        self.current = target.clone()
        self.time += 1
        evicted = torch.where(evict, oldest, torch.full_like(oldest, -1))
        return MemoryUpdate(localized=target, added=~localize, evicted=evicted)

    def snapshot(self) -> MemorySnapshot:
        """Detached copies of the state (safe to keep while the memory goes on updating)."""
        return MemorySnapshot(
            embeddings=self.embeddings.detach().clone(),
            adjacency=self.adjacency.clone(),
            visit_time=self.visit_time.clone(),
            valid=self.valid.clone(),
            current=self.current.clone(),
            time=self.time.clone(),
        )

    @classmethod
    def from_snapshot(cls, snapshot: MemorySnapshot, threshold: float) -> GraphMemory:
        """A memory that continues from ``snapshot`` (a checkpoint, or a copy to try an update on)."""
        b, n, d = snapshot.embeddings.shape
        memory = cls(b, n, d, threshold, device=snapshot.embeddings.device, dtype=snapshot.embeddings.dtype)
        for name in ("embeddings", "adjacency", "visit_time", "valid", "current", "time"):
            setattr(memory, name, getattr(snapshot, name).clone())
        return memory

    def select(self, envs: Tensor) -> GraphMemory:
        """A copy holding only the envs ``envs`` (indices), e.g. to update on terminal observations."""
        idx = torch.as_tensor(envs, device=self.device).long().reshape(-1)
        picked = MemorySnapshot(**{name: getattr(self, name)[idx].clone() for name in (
            "embeddings", "adjacency", "visit_time", "valid", "current", "time")})
        return GraphMemory.from_snapshot(picked, self.threshold)

    def num_nodes(self) -> Tensor:
        """Valid nodes per env, ``[B]`` long."""
        return self.valid.sum(dim=1)
