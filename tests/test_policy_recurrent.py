"""RecurrentPolicy: the sequence path equals the step loop, resets really reset, shapes and RL helpers."""

from __future__ import annotations

import math

import pytest
import torch

from autonav.policy import NO_ACTION, RecurrentPolicy, encode_pointgoal

D, G, A, H = 6, 3, 4, 8


def make_policy(seed: int = 0, dtype: torch.dtype = torch.float64) -> RecurrentPolicy:
    torch.manual_seed(seed)
    policy = RecurrentPolicy(D, G, A, hidden_size=H, goal_embed_dim=5, action_embed_dim=4).to(dtype)
    # Larger actor weights than the PPO init so that differences in the hidden state show in the logits.
    torch.nn.init.normal_(policy.actor.weight, std=1.0)
    return policy


def random_inputs(t: int, n: int, gen: torch.Generator, dtype: torch.dtype = torch.float64):
    feats = torch.randn(t, n, D, generator=gen, dtype=dtype)
    goal = torch.randn(t, n, G, generator=gen, dtype=dtype)
    prev = torch.randint(-1, A, (t, n), generator=gen)
    hidden0 = torch.randn(1, n, H, generator=gen, dtype=dtype)
    return feats, goal, prev, hidden0


def step_loop(policy, feats, goal, prev, hidden, masks):
    logits, values = [], []
    for t in range(feats.shape[0]):
        out = policy.forward_step(feats[t], goal[t], prev[t], hidden, masks[t])
        logits.append(out.logits)
        values.append(out.value)
        hidden = out.hidden
    return torch.stack(logits), torch.stack(values), hidden


def mask_patterns(t: int, n: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    first_only = torch.ones(t, n)
    first_only[0] = 0
    staggered = torch.ones(t, n)
    for i in range(n):
        staggered[i % t, i] = 0
    return {
        "ones": torch.ones(t, n),
        "zeros": torch.zeros(t, n),
        "first_only": first_only,
        "staggered": staggered,
        "random": (torch.rand(t, n, generator=gen) > 0.3).float(),
        "random_bool": torch.rand(t, n, generator=gen) > 0.7,
    }


@pytest.mark.parametrize("t", [1, 2, 5, 16])
@pytest.mark.parametrize("n", [1, 3, 7])
def test_sequence_equals_step_loop(t: int, n: int) -> None:
    policy = make_policy(seed=t * 10 + n)
    gen = torch.Generator().manual_seed(1000 * t + n)
    feats, goal, prev, hidden0 = random_inputs(t, n, gen)
    for name, masks in mask_patterns(t, n, gen).items():
        seq = policy.forward_sequence(feats, goal, prev, hidden0, masks)
        logits, values, hidden = step_loop(policy, feats, goal, prev, hidden0, masks)
        assert seq.logits.shape == (t, n, A) and seq.value.shape == (t, n) and seq.hidden.shape == (1, n, H)
        torch.testing.assert_close(seq.logits, logits, rtol=0, atol=1e-10, msg=name)
        torch.testing.assert_close(seq.value, values, rtol=0, atol=1e-10, msg=name)
        torch.testing.assert_close(seq.hidden, hidden, rtol=0, atol=1e-10, msg=name)


def test_sequence_gradients_equal_step_loop() -> None:
    policy = make_policy(seed=3)
    gen = torch.Generator().manual_seed(3)
    feats, goal, prev, hidden0 = random_inputs(9, 4, gen)
    masks = (torch.rand(9, 4, generator=gen) > 0.3).float()
    grads = []
    for run in ("seq", "loop"):
        policy.zero_grad()
        if run == "seq":
            out = policy.forward_sequence(feats, goal, prev, hidden0, masks)
            loss = out.logits.square().sum() + out.value.sum() + out.hidden.sum()
        else:
            logits, values, hidden = step_loop(policy, feats, goal, prev, hidden0, masks)
            loss = logits.square().sum() + values.sum() + hidden.sum()
        loss.backward()
        grads.append([p.grad.clone() for p in policy.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10)


def test_sequence_runs_one_gru_call_per_run_between_resets() -> None:
    policy = make_policy()
    calls: list[int] = []
    policy.rnn.register_forward_hook(lambda mod, inp, out: calls.append(inp[0].shape[0]))
    gen = torch.Generator().manual_seed(0)
    feats, goal, prev, hidden0 = random_inputs(20, 3, gen)
    masks = torch.ones(20, 3)
    policy.forward_sequence(feats, goal, prev, hidden0, masks)
    assert calls == [20]
    calls.clear()
    masks[[0, 4, 11], [0, 1, 2]] = 0  # resets at t=4 and t=11 (t=0 only resets the initial state)
    masks[11, 0] = 0
    policy.forward_sequence(feats, goal, prev, hidden0, masks)
    assert calls == [4, 7, 9]


def test_masked_step_equals_fresh_zero_state() -> None:
    policy = make_policy()
    gen = torch.Generator().manual_seed(5)
    feats, goal, prev, hidden = random_inputs(1, 5, gen)
    feats, goal, prev = feats[0], goal[0], torch.tensor([0, 1, 2, 3, 1])
    zeros = policy.initial_hidden(5)
    masked = policy.forward_step(feats, goal, prev, hidden, torch.zeros(5))
    fresh = policy.forward_step(feats, goal, prev, zeros, torch.zeros(5))
    fresh_none = policy.forward_step(feats, goal, torch.full((5,), NO_ACTION), zeros, torch.ones(5))
    for other in (fresh, fresh_none):
        torch.testing.assert_close(masked.logits, other.logits, rtol=0, atol=1e-12)
        torch.testing.assert_close(masked.hidden, other.hidden, rtol=0, atol=1e-12)
    # Without the reset the carried state matters (guards against a test that passes trivially).
    carried = policy.forward_step(feats, goal, prev, hidden, torch.ones(5))
    assert (carried.logits - masked.logits).abs().max() > 1e-3


def test_mask_resets_only_its_own_env() -> None:
    policy = make_policy()
    gen = torch.Generator().manual_seed(6)
    feats, goal, prev, hidden = random_inputs(1, 2, gen)
    both = policy.forward_step(feats[0], goal[0], prev[0], hidden, torch.tensor([0.0, 1.0]))
    alone = policy.forward_step(feats[0, 1:], goal[0, 1:], prev[0, 1:], hidden[:, 1:], torch.ones(1))
    torch.testing.assert_close(both.logits[1:], alone.logits, rtol=0, atol=1e-12)


def test_episode_start_uses_no_action_index() -> None:
    policy = make_policy()
    seen: list[torch.Tensor] = []
    policy.action_embed.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].clone()))
    gen = torch.Generator().manual_seed(7)
    feats, goal, _, hidden0 = random_inputs(3, 4, gen)
    prev = torch.tensor([[2, 0, 1, 3], [NO_ACTION, 1, 2, 0], [3, 3, 3, 3]])
    masks = torch.tensor([[0.0, 1, 0, 1], [1, 1, 1, 0], [1, 1, 1, 1]])
    policy.forward_sequence(feats, goal, prev, hidden0, masks)
    expected = torch.tensor([[A, 0, A, 3], [A, 1, 2, A], [3, 3, 3, 3]])
    assert torch.equal(seen[0], expected)
    # At a start the given previous action has no effect at all; elsewhere it does.
    out1 = policy.forward_step(feats[0], goal[0], torch.zeros(4, dtype=torch.long), hidden0, torch.zeros(4))
    out2 = policy.forward_step(feats[0], goal[0], torch.full((4,), 2), hidden0, torch.zeros(4))
    torch.testing.assert_close(out1.logits, out2.logits, rtol=0, atol=0)
    out3 = policy.forward_step(feats[0], goal[0], torch.zeros(4, dtype=torch.long), hidden0, torch.ones(4))
    out4 = policy.forward_step(feats[0], goal[0], torch.full((4,), 2), hidden0, torch.ones(4))
    assert (out3.logits - out4.logits).abs().max() > 1e-4


def test_float32_default_and_shape_errors() -> None:
    policy = RecurrentPolicy(D, G, 3)
    assert policy.hidden_size == 256
    hidden = policy.initial_hidden(2)
    assert hidden.shape == (1, 2, 256) and hidden.dtype == torch.float32
    out = policy.forward_step(torch.randn(2, D), torch.randn(2, G), torch.tensor([0, 2]), hidden, torch.ones(2))
    assert out.logits.shape == (2, 3) and out.value.shape == (2,)
    with pytest.raises(ValueError, match="hidden"):
        policy.forward_step(torch.randn(2, D), torch.randn(2, G), torch.zeros(2), torch.zeros(2, 256), torch.ones(2))
    with pytest.raises(ValueError, match="features"):
        policy.forward_step(torch.randn(2, D + 1), torch.randn(2, G), torch.zeros(2), hidden, torch.ones(2))
    with pytest.raises(ValueError, match="leading shapes"):
        policy.forward_step(torch.randn(2, D), torch.randn(2, G), torch.zeros(3), hidden, torch.ones(2))
    with pytest.raises(ValueError, match="num_actions"):
        RecurrentPolicy(D, G, 1)
    raw = RecurrentPolicy(D, G, 3, hidden_size=4, goal_embed_dim=0)
    assert raw.rnn.input_size == 4 + G + 32


def test_act_and_evaluate_actions_agree() -> None:
    policy = make_policy(dtype=torch.float32)
    gen = torch.Generator().manual_seed(8)
    feats, goal, prev, hidden0 = random_inputs(6, 5, gen, dtype=torch.float32)
    masks = (torch.rand(6, 5, generator=gen) > 0.2).float()
    h = hidden0
    actions, log_probs, values, entropies = [], [], [], []
    sample_gen = torch.Generator().manual_seed(9)
    for t in range(6):
        res = policy.act(feats[t], goal[t], prev[t], h, masks[t], generator=sample_gen)
        actions.append(res.action)
        log_probs.append(res.log_prob)
        values.append(res.value)
        entropies.append(res.entropy)
        h = res.hidden
    actions_t = torch.stack(actions)
    assert actions_t.dtype == torch.long and actions_t.min() >= 0 and actions_t.max() < A
    ev = policy.evaluate_actions(feats, goal, prev, hidden0, masks, actions_t)
    torch.testing.assert_close(ev.log_prob, torch.stack(log_probs), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ev.value, torch.stack(values), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ev.entropy, torch.stack(entropies), rtol=1e-5, atol=1e-5)
    dist = torch.distributions.Categorical(logits=policy.forward_sequence(feats, goal, prev, hidden0, masks).logits)
    torch.testing.assert_close(ev.entropy, dist.entropy(), rtol=1e-5, atol=1e-5)

    # Same generator seed -> same actions; deterministic -> argmax.
    again = policy.act(feats[0], goal[0], prev[0], hidden0, masks[0], generator=torch.Generator().manual_seed(9))
    assert torch.equal(again.action, actions_t[0])
    det = policy.act(feats[0], goal[0], prev[0], hidden0, masks[0], deterministic=True)
    logits = policy.forward_step(feats[0], goal[0], prev[0], hidden0, masks[0]).logits
    assert torch.equal(det.action, logits.argmax(-1))


def test_temperature_sharpens_sampling_but_reports_the_policys_log_prob() -> None:
    policy = make_policy(dtype=torch.float32)
    gen = torch.Generator().manual_seed(3)
    feats, goal, prev, hidden0 = random_inputs(1, 64, gen, dtype=torch.float32)
    masks = torch.ones(64)
    with torch.no_grad():
        policy.actor.weight.mul_(20.0)  # a peaked policy, so the argmax is clear
        logits = policy.forward_step(feats[0], goal[0], prev[0], hidden0, masks).logits

    def act(temperature: float):
        return policy.act(feats[0], goal[0], prev[0], hidden0, masks, generator=torch.Generator().manual_seed(5),
                          temperature=temperature)

    cold, warm = act(1e-4), act(1.0)
    assert torch.equal(cold.action, logits.argmax(-1))  # temperature -> 0 is the argmax
    assert not torch.equal(warm.action, cold.action)
    own = torch.log_softmax(logits, -1).gather(-1, cold.action.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(cold.log_prob, own)  # the untempered policy's, as PPO needs


def test_fresh_policy_is_near_uniform() -> None:
    policy = RecurrentPolicy(D, G, A, hidden_size=32)
    res = policy.act(torch.randn(4, D), torch.randn(4, G), torch.zeros(4), policy.initial_hidden(4), torch.zeros(4))
    torch.testing.assert_close(res.entropy, torch.full((4,), math.log(A)), rtol=0, atol=1e-2)


def test_encode_pointgoal() -> None:
    goal = torch.tensor([[2.0, 0.0], [1.5, math.pi / 2], [3.0, math.pi], [3.0, -math.pi]])
    enc = encode_pointgoal(goal)
    expected = torch.tensor([[2.0, 1.0, 0.0], [1.5, 0.0, 1.0], [3.0, -1.0, 0.0], [3.0, -1.0, 0.0]])
    torch.testing.assert_close(enc, expected, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="pointgoal"):
        encode_pointgoal(torch.zeros(2, 3))
