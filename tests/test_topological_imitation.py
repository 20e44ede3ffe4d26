"""Imitation of the navigation module: online memories per lane, demo boundaries, exact resume."""

from __future__ import annotations

from pathlib import Path

import torch

from autonav.topological.agent import TopologicalAgent
from autonav.topological.config import ImitationConfig
from autonav.topological.imitation import EncodedDemo, ImitationTrainer
from autonav.topological.localization import LocalizationNet
from autonav.topological.navigation import NavigationConfig, TopologicalPolicy
from tests.stand_ins import TinyEncoder

D, E, N = 6, 4, 5


def make_agent(use_memory: bool = True, seed: int = 0) -> TopologicalAgent:
    torch.manual_seed(seed)
    nav = NavigationConfig(hidden_dim=8, gcn_layers=2, heads=2, actor_dim=8, hidden_size=8, use_memory=use_memory,
                           max_time=64)
    loc = LocalizationNet(TinyEncoder(4, 8), 8, E, 8) if use_memory else None
    policy = TopologicalPolicy(D, E if use_memory else 0, N, 4, nav)
    return TopologicalAgent(TinyEncoder(4, D), loc, policy, threshold=0.6)


def make_demos(count: int = 3, seed: int = 1, e: int = E) -> list[EncodedDemo]:
    g = torch.Generator().manual_seed(seed)
    demos = []
    for k in range(count):
        t = 5 + 2 * k
        emb = torch.nn.functional.normalize(torch.randn(t, e, generator=g), dim=-1)
        demos.append(EncodedDemo(features=torch.randn(t, D, generator=g), embeddings=emb,
                                 goal_features=torch.randn(2, D, generator=g),
                                 goal_embeddings=torch.nn.functional.normalize(torch.randn(2, e, generator=g), dim=-1),
                                 goal_index=torch.tensor([0] * (t // 2) + [1] * (t - t // 2)),
                                 actions=torch.randint(0, 4, (t,), generator=g),
                                 executed=torch.randint(0, 3, (t,), generator=g)))
    return demos


CONFIG = ImitationConfig(iterations=6, chunk_len=4, lanes=2, lr=1e-2, checkpoint_every=3, log_every=3)


def test_lanes_reset_memory_only_at_demo_starts() -> None:
    agent = make_agent()
    demos = make_demos()
    trainer = ImitationTrainer(agent, demos, CONFIG, seed=0, out_dir="unused", progress=False)
    _, contexts, masks, prev, _ = trainer._batch()
    # Every lane starts a demonstration at the first step, and only where one ends afterwards.
    assert torch.equal(masks[0], torch.zeros(2))
    first = [len(demos[d]) for d in (trainer._queue(0), trainer._queue(1))]
    for lane, length in enumerate(first):
        expected = torch.ones(4)
        expected[0] = 0.0
        if length < 4:
            expected[length] = 0.0
        assert torch.equal(masks[:, lane], expected)
    assert trainer.memory is not None and int(trainer.memory.num_nodes().min()) >= 1
    assert torch.equal(prev[0], torch.full((2,), -1))  # no previous action at a demonstration's start
    lane0 = demos[trainer._queue(0)]
    assert int(prev[1, 0]) == int(lane0.executed[0])  # then the action executed one step before


def test_resumed_run_equals_uninterrupted(tmp_path: Path) -> None:
    demos = make_demos()
    whole = make_agent()
    ImitationTrainer(whole, demos, CONFIG, seed=0, out_dir=tmp_path / "a", progress=False).run()

    part = make_agent()
    half = ImitationConfig(**{**CONFIG.__dict__, "iterations": 3})
    ImitationTrainer(part, demos, half, seed=0, out_dir=tmp_path / "b", progress=False).run()
    fresh = make_agent()  # same perception; the policy's weights must all come from the checkpoint
    with torch.no_grad():
        for param in fresh.policy.parameters():
            param.add_(torch.randn_like(param))
    result = ImitationTrainer(fresh, demos, CONFIG, seed=0, out_dir=tmp_path / "b", progress=False).run()
    assert result.iterations == 6
    for key, value in whole.policy.state_dict().items():
        assert torch.allclose(value, fresh.policy.state_dict()[key]), key


def test_imitation_fits_the_labels_and_leaves_perception_alone(tmp_path: Path) -> None:
    for use_memory in (True, False):
        agent = make_agent(use_memory)
        before = {k: v.clone() for k, v in agent.encoder.state_dict().items()}
        config = ImitationConfig(iterations=60, chunk_len=4, lanes=2, lr=1e-2, checkpoint_every=60, log_every=10)
        result = ImitationTrainer(agent, make_demos(2, e=E if use_memory else 0), config, seed=0, out_dir=tmp_path / str(use_memory),
                                  progress=False).run()
        assert result.accuracy > 0.6, (use_memory, result)
        assert all(torch.equal(v, agent.encoder.state_dict()[k]) for k, v in before.items())
