"""TopologicalPolicy: masking of empty slots, empty memories, sequence == step loop, RL helpers, gradients."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from autonav.policy import NO_ACTION
from autonav.topological.memory import GraphMemory, MemorySnapshot
from autonav.topological.navigation import NavigationConfig, TopologicalPolicy

D, E, CAP, A = 6, 5, 4, 4
CONFIG = NavigationConfig(hidden_dim=8, gcn_layers=2, heads=2, actor_dim=12, hidden_size=10, max_time=64)


def cosine_similarity(nodes: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    return torch.cosine_similarity(nodes, e.unsqueeze(1), dim=-1).clamp(0.0, 1.0)


def make_policy(seed: int = 0, config: NavigationConfig = CONFIG) -> TopologicalPolicy:
    torch.manual_seed(seed)
    policy = TopologicalPolicy(D, E, CAP, A, config).double()
    # Larger actor weights than the PPO init so that differences in the hidden state show in the logits.
    torch.nn.init.normal_(policy.actor.weight, std=1.0)
    return policy


def rollout_contexts(policy: TopologicalPolicy, masks: torch.Tensor, gen: torch.Generator):
    """Features ``[T, N, D]`` and contexts ``[T, N, G]`` from a memory that is reset where ``masks == 0``."""
    t_len, n = masks.shape
    memory = GraphMemory(n, CAP, E, threshold=0.6, dtype=torch.float64)
    goal_feature = torch.randn(n, D, generator=gen, dtype=torch.float64)
    goal_embedding = torch.randn(n, E, generator=gen, dtype=torch.float64)
    feats, goals = [], []
    for t in range(t_len):
        memory.reset(masks[t] == 0)
        memory.update(torch.randn(n, E, generator=gen, dtype=torch.float64), cosine_similarity)
        feats.append(torch.randn(n, D, generator=gen, dtype=torch.float64))
        goals.append(policy.pack_context(goal_feature, goal_embedding, memory.snapshot()))
    return torch.stack(feats), torch.stack(goals)


def partial_memory(n: int, gen: torch.Generator, steps: int = 2) -> GraphMemory:
    """A memory with at most ``steps`` nodes, so some slots stay empty."""
    memory = GraphMemory(n, CAP, E, threshold=0.99, dtype=torch.float64)
    for _ in range(steps):
        memory.update(torch.randn(n, E, generator=gen, dtype=torch.float64), cosine_similarity)
    return memory


def step_loop(policy, feats, goals, prev, hidden, masks):
    logits, values = [], []
    for t in range(feats.shape[0]):
        out = policy.forward_step(feats[t], goals[t], prev[t], hidden, masks[t])
        logits.append(out.logits)
        values.append(out.value)
        hidden = out.hidden
    return torch.stack(logits), torch.stack(values), hidden


def test_context_dim_and_shapes() -> None:
    policy = make_policy()
    gen = torch.Generator().manual_seed(0)
    memory = partial_memory(3, gen)
    goals = policy.pack_context(torch.zeros(3, D, dtype=torch.float64), torch.zeros(3, E), memory.snapshot())
    assert goals.shape == (3, policy.context_dim)
    out = policy.forward_step(torch.randn(3, D, dtype=torch.float64), goals, torch.zeros(3), policy.initial_hidden(3),
                              torch.ones(3))
    assert out.logits.shape == (3, A) and out.value.shape == (3,) and out.hidden.shape == (1, 3, CONFIG.hidden_size)
    with pytest.raises(ValueError, match="goals"):
        policy.forward_step(torch.zeros(3, D), goals[:, :-1], torch.zeros(3), policy.initial_hidden(3), torch.ones(3))


def test_empty_slots_do_not_change_the_output() -> None:
    policy = make_policy(1)
    gen = torch.Generator().manual_seed(1)
    n = 3
    snap = partial_memory(n, gen).snapshot()
    assert (~snap.valid).any(dim=1).all()
    feats = torch.randn(n, D, generator=gen, dtype=torch.float64)
    g_feat = torch.randn(n, D, generator=gen, dtype=torch.float64)
    g_emb = torch.randn(n, E, generator=gen, dtype=torch.float64)
    hidden, masks, prev = policy.initial_hidden(n), torch.ones(n), torch.full((n,), NO_ACTION)

    def logits(s: MemorySnapshot) -> torch.Tensor:
        return policy.forward_step(feats, policy.pack_context(g_feat, g_emb, s), prev, hidden, masks).logits

    base = logits(snap)
    empty = ~snap.valid
    garbage = torch.randn(snap.embeddings.shape, generator=gen, dtype=torch.float64) * 100
    links = torch.ones_like(snap.adjacency) & ~torch.eye(CAP, dtype=torch.bool)
    altered = dataclasses.replace(
        snap,
        embeddings=torch.where(empty.unsqueeze(-1), garbage, snap.embeddings),
        adjacency=torch.where(empty.unsqueeze(-1) | empty.unsqueeze(-2), links, snap.adjacency),
        visit_time=torch.where(empty, torch.full_like(snap.visit_time, 37), snap.visit_time),
    )
    assert torch.allclose(logits(altered), base, atol=1e-10)
    # ... while a change to a valid node does change it (the check above is not vacuous).
    moved = dataclasses.replace(snap, embeddings=torch.where(snap.valid.unsqueeze(-1), garbage, snap.embeddings))
    assert not torch.allclose(logits(moved), base)


def test_attention_weights_zero_on_empty_slots() -> None:
    policy = make_policy(2)
    gen = torch.Generator().manual_seed(2)
    n = 4
    memory = partial_memory(n, gen, steps=3)
    memory.reset(torch.tensor([3]))  # one env with an empty memory
    goals = policy.pack_context(torch.randn(n, D, dtype=torch.float64), torch.randn(n, E), memory.snapshot())
    w_t, w_goal = policy.attention_weights(torch.randn(n, D, dtype=torch.float64), goals)
    for w in (w_t, w_goal):
        assert w.shape == (n, CAP)
        assert not w[~memory.valid].any()
        assert torch.allclose(w[:3].sum(dim=1), torch.ones(3, dtype=w.dtype))
        assert not w[3].any()


def test_empty_memory_gives_no_nan() -> None:
    policy = make_policy(3)
    n, t_len = 2, 3
    memory = GraphMemory(n, CAP, E, threshold=0.5, dtype=torch.float64)  # never updated: no valid node
    goals = policy.pack_context(torch.randn(n, D, dtype=torch.float64), torch.randn(n, E), memory.snapshot())
    goals = goals.expand(t_len, n, -1)
    feats = torch.randn(t_len, n, D, dtype=torch.float64)
    out = policy.forward_sequence(feats, goals, torch.zeros(t_len, n), policy.initial_hidden(n), torch.ones(t_len, n))
    assert torch.isfinite(out.logits).all() and torch.isfinite(out.value).all()
    (out.logits.sum() + out.value.sum()).backward()
    for name, param in policy.named_parameters():
        assert param.grad is None or torch.isfinite(param.grad).all(), name


@pytest.mark.parametrize("pattern", ["ones", "first_only", "staggered", "random"])
def test_sequence_equals_step_loop(pattern: str) -> None:
    t_len, n = 6, 3
    gen = torch.Generator().manual_seed(4)
    masks = {
        "ones": torch.ones(t_len, n),
        "first_only": torch.cat([torch.zeros(1, n), torch.ones(t_len - 1, n)]),
        "staggered": torch.tensor([[0.0 if t == 2 * i else 1.0 for i in range(n)] for t in range(t_len)]),
        "random": (torch.rand(t_len, n, generator=gen) > 0.3).float(),
    }[pattern]
    policy = make_policy(4)
    feats, goals = rollout_contexts(policy, masks, gen)
    prev = torch.randint(-1, A, (t_len, n), generator=gen)
    hidden0 = torch.randn(1, n, CONFIG.hidden_size, generator=gen, dtype=torch.float64)
    seq = policy.forward_sequence(feats, goals, prev, hidden0, masks)
    logits, values, hidden = step_loop(policy, feats, goals, prev, hidden0, masks)
    assert torch.allclose(seq.logits, logits, atol=1e-10)
    assert torch.allclose(seq.value, values, atol=1e-10)
    assert torch.allclose(seq.hidden, hidden, atol=1e-10)


def test_mask_resets_hidden_state() -> None:
    policy = make_policy(5)
    gen = torch.Generator().manual_seed(5)
    feats, goals = rollout_contexts(policy, torch.ones(1, 2), gen)
    prev, masks = torch.zeros(2), torch.zeros(2)
    a = policy.forward_step(feats[0], goals[0], prev, torch.randn(1, 2, CONFIG.hidden_size, dtype=torch.float64), masks)
    b = policy.forward_step(feats[0], goals[0], prev, policy.initial_hidden(2), masks)
    assert torch.allclose(a.logits, b.logits)


def test_evaluate_actions_reproduces_act() -> None:
    t_len, n = 5, 2
    gen = torch.Generator().manual_seed(6)
    masks = torch.ones(t_len, n)
    masks[0] = 0
    masks[3, 1] = 0
    policy = make_policy(6)
    feats, goals = rollout_contexts(policy, masks, gen)
    hidden0 = policy.initial_hidden(n)
    hidden, prev = hidden0, torch.full((n,), NO_ACTION)
    actions, log_probs, values, prevs = [], [], [], []
    sample_gen = torch.Generator().manual_seed(0)
    for t in range(t_len):
        res = policy.act(feats[t], goals[t], prev, hidden, masks[t], generator=sample_gen)
        actions.append(res.action)
        log_probs.append(res.log_prob)
        values.append(res.value)
        prevs.append(prev)
        hidden, prev = res.hidden, res.action
    ev = policy.evaluate_actions(feats, goals, torch.stack(prevs), hidden0, masks, torch.stack(actions))
    assert torch.allclose(ev.log_prob, torch.stack(log_probs), atol=1e-10)
    assert torch.allclose(ev.value, torch.stack(values), atol=1e-10)
    assert ev.entropy.shape == (t_len, n) and (ev.entropy > 0).all()
    det = policy.act(feats[0], goals[0], prevs[0], hidden0, masks[0], deterministic=True)
    assert torch.equal(det.action, policy.forward_step(feats[0], goals[0], prevs[0], hidden0, masks[0]).logits.argmax(-1))


def test_memoryless_variant() -> None:
    config = dataclasses.replace(CONFIG, use_memory=False)
    policy = make_policy(7, config)
    assert policy.context_dim == D + E
    assert not any("encoder" in name or "dec_" in name for name, _ in policy.named_parameters())
    t_len, n = 4, 2
    goals = policy.pack_context(torch.randn(n, D, dtype=torch.float64), torch.randn(n, E), None)
    assert goals.shape == (n, D + E)
    goals = goals.expand(t_len, n, -1)
    feats = torch.randn(t_len, n, D, dtype=torch.float64)
    masks = torch.ones(t_len, n)
    prev = torch.zeros(t_len, n)
    seq = policy.forward_sequence(feats, goals, prev, policy.initial_hidden(n), masks)
    logits, _, _ = step_loop(policy, feats, goals, prev, policy.initial_hidden(n), masks)
    assert seq.logits.shape == (t_len, n, A) and torch.allclose(seq.logits, logits, atol=1e-10)
    with pytest.raises(ValueError, match="memory-less"):
        policy.attention_weights(feats[0], goals[0])


def test_gradient_reaches_gcn() -> None:
    t_len, n = 3, 2
    gen = torch.Generator().manual_seed(8)
    policy = make_policy(8)
    masks = torch.ones(t_len, n)
    masks[0] = 0
    feats, goals = rollout_contexts(policy, masks, gen)
    out = policy.forward_sequence(feats, goals, torch.zeros(t_len, n), policy.initial_hidden(n), masks)
    target = torch.randint(0, A, (t_len, n), generator=gen)
    loss = torch.nn.functional.cross_entropy(out.logits.reshape(-1, A), target.reshape(-1))
    loss.backward()
    for module in (policy.encoder.input_fc, *policy.encoder.layers, policy.dec_current.query, policy.dec_goal.query):
        assert module.weight.grad is not None and module.weight.grad.abs().sum() > 0
