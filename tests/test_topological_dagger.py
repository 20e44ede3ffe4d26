"""DAgger for the topological agent: expert labels at the learner's poses, mixing, aggregation, resume, errors."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from autonav.config import from_dict
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig
from autonav.search_space import baseline_architecture
from autonav.sim.agent import Action, AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.simulator import Simulator
from autonav.sim.splits import scene_seeds
from autonav.topological import dagger
from autonav.topological.checkpoint import build_agent, load_topological_agent
from autonav.topological.navigation import NavigationConfig
from autonav.topological.stages import run_topological_retrain
from autonav.utils.checkpoint import load_checkpoint
from tests.test_topological_agent import SIZE, TINY_TOPOLOGICAL, tiny_config

pytestmark = pytest.mark.slow  # DAgger rounds: skipped by scripts/test.sh --fast


def _agent(memory: bool = True):
    """An untrained agent that never chooses STOP itself (so its rollouts wander instead of ending at once)."""
    torch.manual_seed(0)
    agent = build_agent(baseline_architecture(4, SIZE), baseline_architecture(4, SIZE) if memory else None, 32, 8,
                        16, 8, 4, 0.6, NavigationConfig(hidden_dim=16, gcn_layers=2, heads=2, actor_dim=16,
                                                        hidden_size=16, use_memory=memory, max_time=64)).eval()
    with torch.no_grad():
        agent.policy.actor.bias[Action.STOP] = -100.0
    return agent


def _spec(beta: float, **kw) -> dagger.RolloutSpec:
    args = dict(round_index=1, beta=beta, seed=3, goals_per_demo=2, bands=("easy",), stop_distance=0.5,
                success_distance=1.0, max_steps_per_goal=15, temperature=0.0)
    return dagger.RolloutSpec(**{**args, **kw})


@pytest.fixture(scope="module")
def sim():
    config = tiny_config()
    simulator = Simulator(scene_seeds("train", 1)[0], config.sim)
    yield simulator
    simulator.close()


def test_labels_are_the_experts_action_at_the_learners_poses(sim: Simulator) -> None:
    played = dagger.rollout(sim, _agent(), _spec(beta=0.0), rollout_id=0)
    demo = played.demo
    assert len(demo) == len(played.poses) > 1
    for t in range(len(demo)):
        goal = played.goals[int(demo.goal_index[t])]
        expert = ShortestPathExpert(sim, (float(goal[0]), float(goal[1])), 0.5, with_stop=True)
        assert int(demo.actions[t]) == expert.action(AgentState(*played.poses[t])), t
    # beta = 0: every executed action is the learner's, never STOP, so the goal's search times out.
    assert int(Action.STOP) not in demo.executed.tolist() and len(demo) == 15
    assert played.outcome["goals_reached"] == 0 and played.outcome["expert_share"] < 1.0


def test_pure_expert_mixing_executes_the_labels_and_reaches_the_goals(sim: Simulator) -> None:
    played = dagger.rollout(sim, _agent(), _spec(beta=1.0, max_steps_per_goal=60), rollout_id=1)
    demo = played.demo
    assert torch.equal(demo.executed, demo.actions)
    assert played.outcome["expert_share"] == 1.0
    assert played.outcome["goals_reached"] == played.outcome["goals_tried"] == 2
    assert int(demo.actions[-1]) == Action.STOP
    assert demo.goal_features.shape == (2, 32) and demo.embeddings.shape == (len(demo), 8)


def test_a_rollout_depends_only_on_its_seed_and_id(sim: Simulator) -> None:
    agent = _agent()
    first = dagger.rollout(sim, agent, _spec(beta=0.5), rollout_id=2)
    dagger.rollout(sim, agent, _spec(beta=0.5), rollout_id=5)  # the simulator moved on in between
    again = dagger.rollout(sim, agent, _spec(beta=0.5), rollout_id=2)
    assert np.array_equal(first.poses, again.poses)
    assert torch.equal(first.demo.executed, again.demo.executed) and torch.equal(first.demo.features, again.demo.features)


def test_memoryless_agent_rolls_out_without_embeddings(sim: Simulator) -> None:
    played = dagger.rollout(sim, _agent(memory=False), _spec(beta=0.5), rollout_id=0)
    assert played.demo.embeddings.shape == (len(played.demo), 0)


@pytest.fixture(scope="module")
def il_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("topo-dagger") / "run"
    run_topological_retrain(baseline_architecture(4, SIZE), tiny_config(), out, stages=["aux", "loc", "il"],
                            progress=False)
    return out


def _copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_dagger_aggregates_rounds_with_the_mixing_schedule_and_resumes_exactly(il_run: Path, tmp_path: Path,
                                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    arch, config = baseline_architecture(4, SIZE), tiny_config()
    whole = _copy_run(il_run, tmp_path / "whole")
    run_topological_retrain(arch, config, whole, stages=["dagger"], resume=True, progress=False)
    rounds = json.loads((whole / "dagger" / "validation.json").read_text())
    assert [r["beta"] for r in rounds] == [0.5, 0.25]  # beta_i = beta * decay ** (i - 1)
    demos = config.topological.demos.demos
    assert [r["demonstrations"] for r in rounds] == [demos + 2, demos + 4]  # D <- D u D_i
    assert load_topological_agent(whole / "dagger" / "agent.pt").stage == "dagger"

    # Interrupted in round 2's training: a resumed run gives the same rounds and the same agent.
    broken = _copy_run(il_run, tmp_path / "broken")
    from autonav.topological import imitation

    real_step = imitation.ImitationTrainer.step
    calls = {"n": 0}

    def failing_step(self):
        calls["n"] += 1
        if calls["n"] == 4:  # round 1 trains 2 updates; this is round 2's second
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(imitation.ImitationTrainer, "step", failing_step)
    with pytest.raises(KeyboardInterrupt):
        run_topological_retrain(arch, config, broken, stages=["dagger"], resume=True, progress=False)
    monkeypatch.setattr(imitation.ImitationTrainer, "step", real_step)
    run_topological_retrain(arch, config, broken, stages=["dagger"], resume=True, progress=False)
    for r in (1, 2):
        a = load_checkpoint(whole / "dagger" / f"round_{r:02d}" / "policy.pt")["policy"]
        b = load_checkpoint(broken / "dagger" / f"round_{r:02d}" / "policy.pt")["policy"]
        assert all(torch.equal(a[k], b[k]) for k in a), r


def test_dagger_refuses_a_round_collected_by_another_policy(il_run: Path, tmp_path: Path) -> None:
    arch, config = baseline_architecture(4, SIZE), tiny_config()
    out = _copy_run(il_run, tmp_path / "run")
    run_topological_retrain(arch, config, out, stages=["dagger"], resume=True, progress=False)
    (out / "dagger" / "agent.pt").unlink()
    (out / "dagger" / "round_02" / "policy.pt").unlink()
    ckpt = load_checkpoint(out / "il" / "agent.pt")
    ckpt["policy"] = {k: v + 0.01 if v.is_floating_point() else v for k, v in ckpt["policy"].items()}
    torch.save(ckpt, out / "il" / "agent.pt")  # "another imitation stage": round 1's collector no longer matches
    (out / "dagger" / "round_01" / "policy.pt").unlink()
    with pytest.raises(ConfigError, match="another policy"):
        run_topological_retrain(arch, config, out, stages=["dagger"], resume=True, progress=False)


def test_dagger_needs_the_imitation_stage(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="stage dagger needs stage il"):
        run_topological_retrain(baseline_architecture(4, SIZE), tiny_config(), tmp_path / "x", stages=["dagger"],
                                progress=False)


@pytest.mark.parametrize("key, value, field", [("beta", 1.5, "beta"), ("beta_decay", -0.1, "beta_decay"),
                                               ("rounds", 0, "rounds"), ("temperature", -1, "temperature"),
                                               ("scenes", 100_000, "scenes"), ("keep", "first", "keep")])
def test_dagger_settings_out_of_range_name_the_field(key: str, value, field: str) -> None:
    data = copy.deepcopy(TINY_TOPOLOGICAL)
    data["topological"]["dagger"][key] = value
    with pytest.raises(ConfigError, match=f"topological.dagger.*{field}"):
        from_dict(ExperimentConfig, data)
