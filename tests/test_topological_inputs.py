"""The topological agent's memory switches and bad inputs (issue 29): `--no-memory` reads no memory, node
eviction at limit N on a hand-built trajectory, and one-line errors for a wrong goal image, N < 1 and a GRU
checkpoint given to the topological evaluator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from autonav.envs.imagenav import IMAGEGOAL_DEPTH_KEY, IMAGEGOAL_KEY
from autonav.errors import CheckpointError, ConfigError
from autonav.evaluation import EvalRun
from autonav.topological.agent import check_goal_image
from autonav.topological.memory import GraphMemory, MemorySnapshot
from tests.stand_ins import one_line_error, save_tiny_agent
from tests.test_topological_goal_head import _obs, tiny_arch, tiny_config


def _scrambled(snapshot: MemorySnapshot, seed: int) -> MemorySnapshot:
    """The same shapes with random embeddings, edges, visit times and valid flags."""
    g = torch.Generator().manual_seed(seed)
    b, n, d = snapshot.embeddings.shape
    adj = torch.rand(b, n, n, generator=g) > 0.5
    adj = (adj | adj.transpose(1, 2)) & ~torch.eye(n, dtype=torch.bool)
    return MemorySnapshot(embeddings=torch.randn(b, n, d, generator=g), adjacency=adj,
                          visit_time=torch.randint(0, 20, (b, n), generator=g), valid=torch.ones(b, n, dtype=torch.bool),
                          current=torch.zeros(b, dtype=torch.long), time=torch.full((b,), 20))


def _logits(agent, obs: dict, scramble: bool, monkeypatch: pytest.MonkeyPatch) -> list[torch.Tensor]:
    """Policy logits over 4 steps of one observation stream, the memory's snapshots scrambled or not."""
    agent.reset_memory()
    with monkeypatch.context() as m:
        if scramble:
            original = GraphMemory.snapshot
            m.setattr(GraphMemory, "snapshot", lambda self: _scrambled(original(self), int(self.time[0])))
        hidden, prev, out = agent.policy.initial_hidden(1), torch.tensor([4]), []
        for t in range(4):
            masks = torch.tensor([0.0 if t == 0 else 1.0])
            features, context = agent.encode_step(obs, masks)
            res = agent.policy.forward_step(features, context, prev, hidden, masks)
            hidden, prev = res.hidden, res.logits.argmax(-1)
            out.append(res.logits)
    return out


def test_no_memory_reads_no_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    """`--no-memory` builds the memory-less baseline: scrambling the graph changes nothing it outputs, while the
    same scramble does change the memory agent's logits (the control that the scramble bites)."""
    from autonav.agents import topological as kind

    config, obs = tiny_config(), _obs(tiny_config())
    memoryless = kind.build(tiny_arch(), config, kind.TopologicalRetrainOptions(no_memory=True)).agent.eval()
    assert not memoryless.use_memory and memoryless.localization is None
    assert memoryless.policy.context_dim == memoryless.policy.feature_dim  # s_goal only
    plain, scrambled = _logits(memoryless, obs, False, monkeypatch), _logits(memoryless, obs, True, monkeypatch)
    assert memoryless.memory is None
    for a, b in zip(plain, scrambled):
        assert torch.equal(a, b)

    memory = kind.build(tiny_arch(), config).agent.eval()
    plain, scrambled = _logits(memory, obs, False, monkeypatch), _logits(memory, obs, True, monkeypatch)
    assert any(not torch.allclose(a, b) for a, b in zip(plain, scrambled))


def _one_hot(i: int, d: int = 8) -> torch.Tensor:
    v = torch.zeros(1, d)
    v[0, i] = 1.0
    return v


def _dot(nodes: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
    return (nodes @ e.unsqueeze(-1)).squeeze(-1).clamp(0.0, 1.0)


@pytest.mark.parametrize("limit", [1, 2, 3, 5])
def test_eviction_at_limit_n_on_a_hand_built_trajectory(limit: int) -> None:
    """Places A B C D B E F (B revisited): the memory holds the ``limit`` places visited most recently, each
    held node's embedding is its place, and an evicted place's edges are gone."""
    trajectory = [0, 1, 2, 3, 1, 4, 5]
    memory = GraphMemory(1, limit, 8, threshold=0.5)
    last_visit: dict[int, int] = {}
    for t, place in enumerate(trajectory):
        up = memory.update(_one_hot(place), _dot)
        last_visit[place] = t
        expected = sorted(last_visit, key=last_visit.get)[-limit:]  # most recent `limit` places
        held = {int(memory.embeddings[0, s].argmax()) for s in range(limit) if bool(memory.valid[0, s])}
        assert held == set(expected), (t, held, expected)
        assert int(memory.num_nodes()[0]) == min(limit, len(last_visit))
        if len(set(trajectory[: t + 1])) > limit and place not in trajectory[:t]:
            assert int(up.evicted[0]) >= 0  # a new place with every slot taken evicts the oldest
        slot_of = {int(memory.embeddings[0, s].argmax()): s for s in range(limit) if bool(memory.valid[0, s])}
        for s in range(limit):  # no edge touches an empty slot
            if not bool(memory.valid[0, s]):
                assert not bool(memory.adjacency[0, s].any())
        if limit >= 2 and t >= 1 and trajectory[t - 1] in slot_of and trajectory[t - 1] != place:
            assert bool(memory.adjacency[0, slot_of[trajectory[t - 1]], slot_of[place]])  # the step's edge


def test_goal_image_of_the_wrong_size_or_channels_is_one_line() -> None:
    view = {"rgb": np.zeros((1, 32, 32, 3), np.uint8), "depth": np.zeros((1, 32, 32, 1), np.float32)}
    check_goal_image({**view, IMAGEGOAL_KEY: np.zeros((1, 32, 32, 3), np.uint8),
                      IMAGEGOAL_DEPTH_KEY: np.zeros((1, 32, 32, 1), np.float32)})
    for key, bad in ((IMAGEGOAL_KEY, np.zeros((1, 64, 64, 3), np.uint8)),
                     (IMAGEGOAL_KEY, np.zeros((1, 32, 32, 1), np.uint8)),
                     (IMAGEGOAL_DEPTH_KEY, np.zeros((1, 32, 32, 3), np.float32))):
        obs = {**view, IMAGEGOAL_KEY: np.zeros((1, 32, 32, 3), np.uint8),
               IMAGEGOAL_DEPTH_KEY: np.zeros((1, 32, 32, 1), np.float32), key: bad}
        with pytest.raises(ConfigError, match=key) as err:
            check_goal_image(obs)
        assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def topological_pt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from autonav.agents import topological as kind

    path = tmp_path_factory.mktemp("topo") / "agent.pt"
    kind.save(path, kind.build(tiny_arch(), tiny_config()))
    return path


@pytest.mark.parametrize("value", ["0", "-3"])
def test_node_limit_below_one_is_one_line(topological_pt: Path, tmp_path: Path, value: str,
                                          capsys: pytest.CaptureFixture) -> None:
    from autonav.cli import main as autonav_main

    code = autonav_main(["eval", "--checkpoint", str(topological_pt), f"--max-nodes={value}", "--episodes", "1",
                         "--out", str(tmp_path / "r.json"), "--no-progress"])
    assert code == 2 and "--max-nodes" in one_line_error(capsys)


def test_stop_flags_are_checked(topological_pt: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from autonav.cli import main as autonav_main

    for flags, needle in ((["--stop", "goal_head"], "no goal-reached head"), (["--stop", "never"], "--stop"),
                          (["--stop-threshold", "1.5"], "--stop-threshold")):
        code = autonav_main(["eval", "--checkpoint", str(topological_pt), *flags, "--episodes", "1",
                             "--out", str(tmp_path / "r.json"), "--no-progress"])
        assert code == 2 and needle in one_line_error(capsys)


def test_gru_checkpoint_given_to_the_topological_evaluator(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from autonav.agents import topological as kind
    from autonav.cli import main as autonav_main
    from autonav.retrain.agent import load_agent
    from autonav.topological.checkpoint import load_topological_agent

    gru = save_tiny_agent(tmp_path / "gru" / "agent.pt")
    with pytest.raises(CheckpointError, match="not a topological agent"):
        load_topological_agent(gru)
    ckpt = load_agent(gru)
    with pytest.raises(CheckpointError, match="needs a topological agent") as err:
        kind.evaluator(ckpt, None, kind.TopologicalEvalOptions(), EvalRun(checkpoint=str(gru)))
    assert "\n" not in str(err.value)
    code = autonav_main(["eval", "--checkpoint", str(gru), "--max-nodes", "5", "--episodes", "1",
                         "--out", str(tmp_path / "r.json"), "--no-progress"])
    assert code == 2 and "--max-nodes" in one_line_error(capsys)
