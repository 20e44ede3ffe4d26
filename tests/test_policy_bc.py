"""Behavioural cloning: the soft-label loss on hand-made values, BPTT chunking, and a tiny overfit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from autonav.errors import EpisodeError
from autonav.policy import (
    NO_ACTION,
    Demonstration,
    RecurrentPolicy,
    bc_accuracy,
    bc_loss,
    BlockedWeights,
    blocked_steps,
    inflection_coefficient,
    inflection_weights,
    is_inflection,
    iter_bptt_batches,
    one_hot_labels,
    plan_chunks,
)

# ---------------------------------------------------------------------- loss


def test_bc_loss_known_values() -> None:
    # probs [0.25, 0.75]: logits log 1, log 3.
    logits = torch.tensor([[0.0, math.log(3.0)]])
    soft = torch.tensor([[0.5, 0.5]])
    expected = -(0.5 * math.log(0.25) + 0.5 * math.log(0.75))
    assert bc_loss(logits, soft).item() == pytest.approx(expected, abs=1e-6)
    assert bc_loss(logits, torch.tensor([1])).item() == pytest.approx(-math.log(0.75), abs=1e-6)
    assert bc_loss(logits, torch.tensor([0])).item() == pytest.approx(-math.log(0.25), abs=1e-6)
    assert bc_loss(torch.zeros(2, 3, 4), torch.zeros(2, 3, dtype=torch.long)).item() == pytest.approx(math.log(4))


def test_hard_labels_are_one_hot_soft_labels() -> None:
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(5, 3, 4, generator=gen)
    hard = torch.randint(0, 4, (5, 3), generator=gen)
    soft = torch.from_numpy(one_hot_labels(hard.numpy(), 4))
    torch.testing.assert_close(bc_loss(logits, hard), bc_loss(logits, soft))


def test_bc_loss_masks_padding() -> None:
    logits = torch.tensor([[[0.0, math.log(3.0)], [100.0, -100.0]]])  # [T=1, N=2, A=2]
    target = torch.tensor([[[0.0, 1.0], [0.0, 1.0]]])  # step 2 would cost ~200
    valid = torch.tensor([[True, False]])
    assert bc_loss(logits, target, valid).item() == pytest.approx(-math.log(0.75), abs=1e-6)
    assert bc_loss(logits, target, valid.float()).item() == pytest.approx(-math.log(0.75), abs=1e-6)
    # Mean over valid steps, not over all steps.
    both = bc_loss(logits, target, torch.tensor([[True, True]])).item()
    assert both == pytest.approx((-math.log(0.75) + 200.0) / 2, rel=1e-4)
    # No valid step: zero, not NaN, and still backpropagates.
    logits.requires_grad_(True)
    empty = bc_loss(logits, target, torch.zeros(1, 2, dtype=torch.bool))
    empty.backward()
    assert empty.item() == 0.0 and logits.grad is not None
    with pytest.raises(ValueError, match="soft labels"):
        bc_loss(logits, torch.zeros(1, 2, 3))
    with pytest.raises(ValueError, match="valid"):
        bc_loss(logits, target, torch.ones(2, 1))


def test_bc_accuracy() -> None:
    logits = torch.tensor([[2.0, 0.0], [0.0, 2.0], [2.0, 0.0]])
    target = torch.tensor([[0.9, 0.1], [0.9, 0.1], [0.2, 0.8]])
    assert bc_accuracy(logits, target).item() == pytest.approx(1 / 3)
    assert bc_accuracy(logits, target, torch.tensor([1, 0, 0])).item() == pytest.approx(1.0)


# ---------------------------------------------------------------------- chunking


def make_demos(lengths: list[int], seed: int = 0, num_actions: int = 3, obs_dim: int = 2) -> list[Demonstration]:
    rng = np.random.default_rng(seed)
    demos = []
    for i, length in enumerate(lengths):
        steps = np.arange(length)
        # Observation encodes (episode, step) so that gathered values can be checked.
        obs = np.stack([np.full(length, i), steps] + [rng.normal(size=length)] * (obs_dim - 2), axis=1)
        action = rng.integers(0, num_actions, size=length)
        label = rng.dirichlet(np.ones(num_actions), size=length).astype(np.float32)
        goal = rng.normal(size=(length, 3)).astype(np.float32)
        demos.append(Demonstration(obs.astype(np.float32), goal, action, label))
    return demos


@pytest.mark.parametrize(
    ("lengths", "chunk_len", "num_lanes"),
    [([5], 2, 1), ([1, 1, 1], 4, 2), ([7, 3, 12, 1, 9, 4], 4, 3), ([10, 10], 10, 2), ([3, 8, 2, 6], 5, 6)],
)
def test_chunks_cover_every_step_once_in_order(lengths: list[int], chunk_len: int, num_lanes: int) -> None:
    demos = make_demos(lengths, seed=len(lengths))
    batches = list(iter_bptt_batches(demos, chunk_len, num_lanes, rng=np.random.default_rng(1)))
    assert all(b.masks.shape == (chunk_len, num_lanes) for b in batches)
    # Concatenate each lane over batches: that is the stream the carried hidden state sees.
    lane = {k: torch.cat([getattr(b, k) for b in batches]) for k in ("episode", "step", "masks", "valid",
                                                                       "prev_action", "observation", "label", "action")}
    seen: dict[int, int] = {}
    for n in range(num_lanes):
        ep, st, valid = lane["episode"][:, n], lane["step"][:, n], lane["valid"][:, n]
        real = int(valid.sum())
        assert valid[:real].all() and not valid[real:].any(), "padding only at a lane's tail"
        assert (ep[real:] == -1).all() and (lane["masks"][real:, n] == 0).all()
        t = 0
        while t < real:
            e = int(ep[t])
            assert e not in seen, "an episode appears in one lane, once"
            length = lengths[e]
            seen[e] = n
            assert (ep[t : t + length] == e).all(), "episode steps are consecutive"
            assert torch.equal(st[t : t + length], torch.arange(length)), "steps in order"
            masks = lane["masks"][t : t + length, n]
            assert masks[0] == 0 and (masks[1:] == 1).all()
            prev = lane["prev_action"][t : t + length, n]
            assert prev[0] == NO_ACTION
            assert torch.equal(prev[1:], torch.from_numpy(demos[e].action[:-1]).long())
            obs = lane["observation"][t : t + length, n]
            assert (obs[:, 0] == e).all() and torch.equal(obs[:, 1], torch.arange(length, dtype=obs.dtype))
            torch.testing.assert_close(lane["label"][t : t + length, n], torch.from_numpy(demos[e].label))
            assert torch.equal(lane["action"][t : t + length, n], torch.from_numpy(demos[e].action).long())
            t += length
    assert sorted(seen) == list(range(len(lengths)))


def test_plan_is_balanced_and_shuffled_by_rng() -> None:
    lengths = [5] * 8
    plan = plan_chunks(lengths, 5, 4)
    assert plan.num_batches == 2 and plan.chunk_len == 5 and plan.num_lanes == 4
    assert (plan.episode >= 0).all()  # 40 steps in 4 lanes of 10: no padding
    assert plan_chunks([9] + [1] * 9, 9, 2).num_batches == 1  # 9 | 1+...+1: each episode to the emptiest lane
    a = plan_chunks(lengths, 5, 4, np.random.default_rng(0)).episode
    b = plan_chunks(lengths, 5, 4, np.random.default_rng(1)).episode
    assert not np.array_equal(a, b)
    with pytest.raises(EpisodeError):
        plan_chunks([3, 0], 2, 1)


def test_bad_demonstration_is_named() -> None:
    demos = make_demos([4, 3])
    bad = Demonstration(demos[1].observation, demos[1].goal[:2], demos[1].action, demos[1].label)
    with pytest.raises(EpisodeError, match="demonstration 1: goal"):
        list(iter_bptt_batches([demos[0], bad], 2, 1))


def test_carried_hidden_equals_whole_episode_forward() -> None:
    """Running the chunks in order, carrying the hidden state, gives each episode's full-sequence output."""
    lengths = [7, 3, 12, 1, 9]
    demos = make_demos(lengths, obs_dim=4)
    torch.manual_seed(0)
    policy = RecurrentPolicy(4, 3, 3, hidden_size=8).double()
    torch.nn.init.normal_(policy.actor.weight)
    h = policy.initial_hidden(2)
    logits: dict[tuple[int, int], torch.Tensor] = {}
    for batch in iter_bptt_batches(demos, 4, 2, rng=np.random.default_rng(3)):
        out = policy.forward_sequence(batch.observation, batch.goal, batch.prev_action, h, batch.masks)
        h = out.hidden.detach()
        for t, n in zip(*torch.nonzero(batch.valid, as_tuple=True)):
            logits[(int(batch.episode[t, n]), int(batch.step[t, n]))] = out.logits[t, n]
    for e, demo in enumerate(demos):
        length = len(demo)
        prev = torch.cat([torch.tensor([NO_ACTION]), torch.from_numpy(demo.action[:-1])]).view(length, 1)
        masks = torch.ones(length, 1)
        masks[0] = 0
        full = policy.forward_sequence(
            torch.from_numpy(demo.observation).view(length, 1, -1),
            torch.from_numpy(demo.goal).view(length, 1, -1),
            prev,
            torch.randn(1, 1, 8, dtype=torch.float64),  # ignored: mask 0 at step 0
            masks,
        )
        got = torch.stack([logits[(e, s)] for s in range(length)])
        torch.testing.assert_close(got, full.logits[:, 0], rtol=0, atol=1e-10)


# ---------------------------------------------------------------------- overfit


def test_overfit_fixed_action_sequence() -> None:
    """BC on one 24-step episode (random features, constant goal) learns its action sequence exactly,
    through the full pipeline: chunking (T=8, so the hidden state is carried), masks, loss, Adam."""
    rng = np.random.default_rng(0)
    length, feat_dim = 24, 16
    actions = rng.integers(0, 3, size=length)
    demo = Demonstration(
        observation=rng.normal(size=(length, feat_dim)).astype(np.float32),
        goal=np.zeros((length, 3), dtype=np.float32),
        action=actions,
        label=one_hot_labels(actions, 3),
    )
    batches = list(iter_bptt_batches([demo], chunk_len=8, num_lanes=1))
    torch.manual_seed(0)
    policy = RecurrentPolicy(feat_dim, 3, 3, hidden_size=32)
    optim = torch.optim.Adam(policy.parameters(), lr=3e-3)
    first_loss = None
    for _ in range(100):
        h = policy.initial_hidden(1)
        for batch in batches:
            out = policy.forward_sequence(batch.observation, batch.goal, batch.prev_action, h, batch.masks)
            loss = bc_loss(out.logits, batch.label, batch.valid)
            optim.zero_grad()
            loss.backward()
            optim.step()
            h = out.hidden.detach()
            first_loss = first_loss if first_loss is not None else loss.item()
    assert first_loss == pytest.approx(math.log(3), abs=0.05)
    h = policy.initial_hidden(1)
    predicted = []
    with torch.no_grad():
        for batch in batches:
            out = policy.forward_sequence(batch.observation, batch.goal, batch.prev_action, h, batch.masks)
            h = out.hidden
            predicted.append(out.logits.argmax(-1)[:, 0])
            assert bc_loss(out.logits, batch.label, batch.valid).item() < 0.1
    assert np.array_equal(torch.cat(predicted).numpy(), actions)


def test_overfit_needs_memory() -> None:
    """With constant features and goal, the previous action does not determine the next one here
    (0 is followed by 0, 1 and 2), so only the GRU state can tell the steps apart."""
    actions = np.array([0, 0, 1, 0, 1, 1, 2, 0, 2, 2, 1, 0])
    length = len(actions)
    demo = Demonstration(np.zeros((length, 4), np.float32), np.zeros((length, 3), np.float32), actions,
                         one_hot_labels(actions, 3))
    (batch,) = list(iter_bptt_batches([demo], chunk_len=length, num_lanes=1))
    torch.manual_seed(0)
    policy = RecurrentPolicy(4, 3, 3, hidden_size=32)
    optim = torch.optim.Adam(policy.parameters(), lr=1e-2)
    for _ in range(80):
        out = policy.forward_sequence(batch.observation, batch.goal, batch.prev_action,
                                      policy.initial_hidden(1), batch.masks)
        loss = bc_loss(out.logits, batch.label, batch.valid)
        optim.zero_grad()
        loss.backward()
        optim.step()
    assert loss.item() < 0.05
    assert np.array_equal(out.logits.argmax(-1)[:, 0].numpy(), actions)


def test_inflections_are_where_repeating_the_last_action_is_not_best() -> None:
    # Soft labels over (FORWARD, LEFT, RIGHT); previous actions taken.
    label = torch.tensor([[1.0, 0.0, 0.0],   # episode start: an inflection
                          [1.0, 0.0, 0.0],   # forward after forward: not
                          [0.0, 1.0, 0.0],   # left after forward: an inflection
                          [0.0, 0.5, 0.5],   # left or right after left: left is still best, not
                          [1.0, 0.0, 0.0]])  # forward after right: an inflection
    prev = torch.tensor([NO_ACTION, 0, 0, 1, 2])
    assert is_inflection(label, prev).tolist() == [True, False, True, False, True]
    assert is_inflection(torch.tensor([0, 0, 1]), torch.tensor([NO_ACTION, 0, 0])).tolist() == [True, False, True]
    torch.testing.assert_close(inflection_weights(label, prev, 2.5), torch.tensor([2.5, 1.0, 2.5, 1.0, 2.5]))
    demo = Demonstration(observation=np.zeros((5, 1)), goal=np.zeros((5, 2)), action=np.array([0, 0, 1, 2, 0]),
                         label=label.numpy())
    assert inflection_coefficient([demo]) == pytest.approx(5 / 3)


def test_blocked_steps_are_forward_steps_that_left_the_gps_compass_reading_unchanged() -> None:
    # (distance, angle) to the goal; actions taken: forward (blocked), forward (moved), left, forward (blocked)
    goal = np.array([[2.0, 0.0], [2.0, 0.0], [1.75, 0.0], [1.75, 0.17], [1.75, 0.17]], dtype=np.float32)
    action = np.array([0, 0, 1, 0, 0])
    assert blocked_steps(goal, action).tolist() == [False, True, False, False, True]
    # a turn that leaves the reading unchanged (impossible in the sim, but not a blocked forward) is not counted
    assert blocked_steps(np.zeros((3, 2)), np.array([1, 2, 0])).tolist() == [False, False, False]
    demos = [Demonstration(observation=np.zeros((5, 1)), goal=goal, action=action, label=np.zeros(5, dtype=np.int64)),
             Demonstration(observation=np.zeros((2, 1)), goal=np.zeros((2, 2)), action=np.array([0, 0]),
                           label=np.zeros(2, dtype=np.int64))]
    weights = BlockedWeights(demos, 4.0)
    assert weights.count == 3
    episode = torch.tensor([[0, 1], [0, 1], [0, -1]])
    step = torch.tensor([[0, 0], [1, 1], [4, -1]])  # the last lane is padding at t = 2
    torch.testing.assert_close(weights(episode, step), torch.tensor([[1.0, 1.0], [4.0, 4.0], [4.0, 1.0]]))


def test_weighted_bc_loss_is_the_weighted_mean_over_valid_steps() -> None:
    logits = torch.tensor([[0.0, math.log(3.0)], [0.0, math.log(3.0)], [5.0, -5.0]])
    target = torch.tensor([1, 0, 1])
    ce = torch.tensor([-math.log(0.75), -math.log(0.25), 10.0 + math.log1p(math.exp(-10.0))])
    weight = torch.tensor([3.0, 1.0, 7.0])
    valid = torch.tensor([True, True, False])
    expected = (3 * ce[0] + ce[1]) / 4
    assert bc_loss(logits, target, valid, weight).item() == pytest.approx(expected.item(), abs=1e-5)
    assert bc_loss(logits, target, None, weight).item() == pytest.approx(((ce * weight).sum() / 11).item(), abs=1e-5)
    assert bc_loss(logits, target, valid, torch.ones(3)).item() == pytest.approx(bc_loss(logits, target, valid).item())
    with pytest.raises(ValueError, match="weight"):
        bc_loss(logits, target, valid, torch.ones(2))
