"""GraphMemory: localisation, node creation, edges, eviction, resets, batching, packing; normalized_adjacency."""

from __future__ import annotations

import math

import pytest
import torch

from autonav.topological.memory import (
    GraphMemory,
    MemoryConfig,
    MemorySnapshot,
    normalized_adjacency,
    packed_size,
)

D = 4


def dot_similarity(nodes: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    """Dot product clipped to [0, 1]: unit basis vectors are 1 with themselves and 0 with each other."""
    return (nodes @ e.unsqueeze(-1)).squeeze(-1).clamp(0.0, 1.0)


def basis(i: int, scale: float = 1.0) -> torch.Tensor:
    v = torch.zeros(D)
    v[i] = scale
    return v


def step(memory: GraphMemory, *vectors: torch.Tensor):
    return memory.update(torch.stack(vectors), dot_similarity)


def edges(memory: GraphMemory, env: int = 0) -> set[tuple[int, int]]:
    a = memory.adjacency[env]
    return {(i, j) for i, j in a.nonzero().tolist() if i < j}


def test_first_update_creates_node_zero() -> None:
    memory = GraphMemory(1, 5, D, threshold=0.5)
    assert memory.current.tolist() == [-1]
    up = step(memory, basis(2))
    assert up.localized.tolist() == [0] and up.added.tolist() == [True] and up.evicted.tolist() == [-1]
    assert memory.valid[0].tolist() == [True, False, False, False, False]
    assert torch.equal(memory.embeddings[0, 0], basis(2))
    assert memory.current.tolist() == [0] and memory.time.tolist() == [1]
    assert edges(memory) == set()


def test_similar_embedding_localises_and_replaces() -> None:
    memory = GraphMemory(1, 5, D, threshold=0.5)
    step(memory, basis(0))
    step(memory, basis(1))  # new node 1 at time 1
    up = step(memory, basis(0, 0.9))  # close to node 0 (0.9 > 0.5)
    assert up.localized.tolist() == [0] and up.added.tolist() == [False]
    assert memory.num_nodes().tolist() == [2]
    assert torch.allclose(memory.embeddings[0, 0], basis(0, 0.9))
    assert memory.visit_time[0, :2].tolist() == [2, 1]
    assert memory.current.tolist() == [0]


def test_dissimilar_adds_node_linked_to_previous_and_return_links() -> None:
    memory = GraphMemory(1, 5, D, threshold=0.5)
    step(memory, basis(0))
    up = step(memory, basis(1))
    assert up.localized.tolist() == [1] and up.added.tolist() == [True]
    assert edges(memory) == {(0, 1)}
    step(memory, basis(2))
    assert edges(memory) == {(0, 1), (1, 2)}
    step(memory, basis(0))  # back at node 0: closes the loop
    assert edges(memory) == {(0, 1), (1, 2), (0, 2)}
    step(memory, basis(0))  # staying at the same node adds no self-loop
    assert not memory.adjacency[0].diagonal().any()
    assert torch.equal(memory.adjacency, memory.adjacency.transpose(1, 2))


def test_below_threshold_is_not_close() -> None:
    memory = GraphMemory(1, 3, D, threshold=0.75)
    step(memory, basis(0))
    up = step(memory, basis(0, 0.75))  # equal to the threshold: not "> epsilon"
    assert up.added.tolist() == [True] and memory.num_nodes().tolist() == [2]


def test_eviction_removes_oldest_and_its_edges() -> None:
    memory = GraphMemory(1, 3, D, threshold=0.5)
    step(memory, basis(0))  # node 0, t=0
    step(memory, basis(1))  # node 1, t=1, edge 0-1
    step(memory, basis(0))  # back to node 0, t=2 -> node 1 is now the oldest
    step(memory, basis(2))  # node 2, t=3, edge 0-2
    assert edges(memory) == {(0, 1), (0, 2)}
    up = step(memory, basis(3))  # full: evict node 1 (visit time 1), reuse its slot
    assert up.evicted.tolist() == [1] and up.localized.tolist() == [1] and up.added.tolist() == [True]
    assert torch.equal(memory.embeddings[0, 1], basis(3))
    assert memory.visit_time[0].tolist() == [2, 4, 3]
    # The old 0-1 edge is gone; the new node links to the previous one (node 2).
    assert edges(memory) == {(0, 2), (1, 2)}


def test_eviction_ties_take_lowest_index() -> None:
    memory = GraphMemory(1, 2, D, threshold=0.5)
    step(memory, basis(0))
    step(memory, basis(1))
    memory.visit_time[0] = torch.tensor([5, 5])
    up = step(memory, basis(2))
    assert up.evicted.tolist() == [0]


def test_capacity_one() -> None:
    memory = GraphMemory(1, 1, D, threshold=0.5)
    step(memory, basis(0))
    up = step(memory, basis(1))
    assert up.evicted.tolist() == [0] and up.localized.tolist() == [0]
    assert torch.equal(memory.embeddings[0, 0], basis(1))
    assert not memory.adjacency.any() and memory.num_nodes().tolist() == [1]
    up = step(memory, basis(1))
    assert up.added.tolist() == [False] and up.evicted.tolist() == [-1]


def test_batched_envs_are_independent_and_reset_clears_only_chosen() -> None:
    memory = GraphMemory(2, 4, D, threshold=0.5)
    step(memory, basis(0), basis(0))
    step(memory, basis(1), basis(0))  # env 0 adds a node, env 1 stays
    step(memory, basis(2), basis(3))
    assert memory.num_nodes().tolist() == [3, 2]
    assert edges(memory, 0) == {(0, 1), (1, 2)} and edges(memory, 1) == {(0, 1)}
    assert memory.current.tolist() == [2, 1]

    memory.reset(torch.tensor([False, True]))
    assert memory.num_nodes().tolist() == [3, 0]
    assert memory.current.tolist() == [2, -1] and memory.time.tolist() == [3, 0]
    assert not memory.adjacency[1].any() and not memory.embeddings[1].any()
    step(memory, basis(2), basis(1))  # env 1 starts afresh in slot 0 without an edge
    assert memory.current.tolist() == [2, 0] and edges(memory, 1) == set()
    assert memory.visit_time[1, 0].item() == 0

    memory.reset(torch.tensor([0]))  # index form
    assert memory.num_nodes().tolist() == [0, 1]


def test_similarity_only_sees_valid_nodes() -> None:
    memory = GraphMemory(1, 3, D, threshold=0.5)
    step(memory, basis(0))
    memory.embeddings[0, 2] = basis(1)  # garbage in an empty slot must not be matched
    up = step(memory, basis(1))
    assert up.added.tolist() == [True] and up.localized.tolist() == [1]


def test_pack_unpack_round_trip() -> None:
    memory = GraphMemory(2, 4, D, threshold=0.5)
    for vectors in ((basis(0), basis(3)), (basis(1), basis(3)), (basis(2), basis(0)), (basis(0), basis(1))):
        step(memory, *vectors)
    snap = memory.snapshot()
    flat = snap.pack()
    assert flat.shape == (2, packed_size(4, D)) and flat.dtype == torch.float32
    assert MemorySnapshot.packed_size(4, D) == packed_size(4, D)
    back = MemorySnapshot.unpack(flat, 4, D)
    for name in ("embeddings", "adjacency", "visit_time", "valid", "current", "time"):
        got, want = getattr(back, name), getattr(snap, name)
        assert got.dtype == want.dtype and torch.equal(got, want), name
    # Any leading dims: [T, B, P].
    stacked = MemorySnapshot.unpack(torch.stack([flat, flat, flat]), 4, D)
    assert stacked.adjacency.shape == (3, 2, 4, 4) and torch.equal(stacked.current[1], snap.current)
    with pytest.raises(ValueError, match="last dim"):
        MemorySnapshot.unpack(flat[:, :-1], 4, D)


def test_snapshot_is_a_copy() -> None:
    memory = GraphMemory(1, 3, D, threshold=0.5)
    step(memory, basis(0))
    snap = memory.snapshot()
    step(memory, basis(1))
    assert snap.valid[0].tolist() == [True, False, False]


def test_large_times_pack_exactly() -> None:
    memory = GraphMemory(1, 2, D, threshold=0.5)
    step(memory, basis(0))
    memory.time[:] = 2**24 - 1
    step(memory, basis(1))
    back = MemorySnapshot.unpack(memory.snapshot().pack(), 2, D)
    assert back.visit_time[0, 1].item() == 2**24 - 1 and back.time.item() == 2**24


def test_normalized_adjacency_hand_computed() -> None:
    # Path 0 - 1 - 2: A + I degrees (2, 3, 2).
    a = torch.tensor([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=torch.bool)
    valid = torch.ones(3, dtype=torch.bool)
    got = normalized_adjacency(a, valid)
    s6 = 1.0 / math.sqrt(6.0)
    want = torch.tensor([[1 / 2, s6, 0.0], [s6, 1 / 3, s6], [0.0, s6, 1 / 2]])
    assert torch.allclose(got, want)


def test_normalized_adjacency_zero_for_invalid_nodes() -> None:
    a = torch.tensor([[0, 1, 1], [1, 0, 1], [1, 1, 0]], dtype=torch.bool)
    valid = torch.tensor([True, True, False])
    got = normalized_adjacency(a.unsqueeze(0).expand(2, 3, 3), valid.unsqueeze(0).expand(2, 3))
    assert got.shape == (2, 3, 3)
    assert not got[:, 2].any() and not got[:, :, 2].any()
    # The two valid nodes form a single edge: degrees 2, every entry 1/2.
    assert torch.allclose(got[0, :2, :2], torch.full((2, 2), 0.5))
    empty = normalized_adjacency(a, torch.zeros(3, dtype=torch.bool))
    assert not empty.any() and not empty.isnan().any()


def test_memory_config_validation() -> None:
    assert MemoryConfig().capacity(500) == 100
    assert MemoryConfig(max_nodes=None).capacity(500) == 501
    for bad in ({"max_nodes": 0}, {"threshold": 0.0}, {"threshold": 1.0}, {"max_nodes": True}):
        with pytest.raises(ValueError):
            MemoryConfig(**bad)
