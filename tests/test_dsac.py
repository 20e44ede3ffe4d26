"""Issue 31: the target-driven siamese actor-critic (``dsac``) - symmetry, scene-specific heads, the LSTM
head's reset, DAgger's labels, stage resume, retrain -> eval through the CLI, and its one-line errors."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from autonav.dsac.config import DSACConfig, DSACModelConfig, TargetConfig
from autonav.dsac.model import SiameseActorCritic, clear_absent_heads
from autonav.dsac.symmetry import INVERSE_ACTION, symmetric_swap
from autonav.dsac.targets import SceneSims, Target
from autonav.errors import CheckpointError, ConfigError, EpisodeError
from autonav.search_space import baseline_architecture, build_encoder, save_architecture
from autonav.sim.agent import Action
from autonav.sim.simulator import SimConfig
from tests.stand_ins import one_line_error

SIZE = 32
SIM = SimConfig(width=SIZE, height=SIZE, forward_step=0.5, turn_degrees=45.0)
FWD, LEFT, RIGHT = int(Action.MOVE_FORWARD), int(Action.TURN_LEFT), int(Action.TURN_RIGHT)

TINY = {
    "seed": 1,
    "sim": {"width": SIZE, "height": SIZE, "forward_step": 0.5, "turn_degrees": 45},
    "encoder": {"feature_dim": 16},
    "dsac": {
        "scenes": [0],
        "targets_per_scene": 2,
        "task": {"max_steps": 30, "max_start_distance": 2.5},
        "model": {"fusion_dim": 16, "hidden_dim": 8},
        "dagger": {"rounds": 2, "demo_episodes": 2, "episodes": 2, "iterations": 4, "max_steps": 12, "envs": 2,
                   "batch_size": 8, "log_every": 2, "checkpoint_every": 2},
        "a2c": {"total_steps": 0, "num_envs": 2, "num_steps": 3, "validate_every": 1, "log_every": 1,
                "checkpoint_every": 1},
        "validation": {"episodes_per_target": 1, "eval_episodes_per_target": 1, "envs": 2},
    },
}


def tiny(**dsac: object) -> dict:
    doc = json.loads(json.dumps(TINY))
    for key, value in dsac.items():
        node = doc["dsac"]
        *parents, leaf = key.split("__")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return doc


def net(scenes: tuple[str, ...] = ("a", "b"), head: str = "feedforward", feature_dim: int = 8) -> SiameseActorCritic:
    torch.manual_seed(0)
    return SiameseActorCritic(build_encoder(baseline_architecture(4, SIZE), feature_dim), feature_dim, scenes,
                              fusion_dim=12, hidden_dim=6, head=head)


@pytest.fixture()
def inputs(tmp_path: Path) -> tuple[Path, Path]:
    arch = tmp_path / "arch.json"
    save_architecture(baseline_architecture(4, SIZE), arch, feature_dim=16)
    config = tmp_path / "dsac.yaml"
    config.write_text(yaml.safe_dump(TINY))
    return arch, config


# -- symmetry ------------------------------------------------------------------------------------------------
def test_the_swap_exchanges_the_inputs_and_maps_each_action_to_its_inverse() -> None:
    assert INVERSE_ACTION == {FWD: None, LEFT: RIGHT, RIGHT: LEFT}
    view, goal = torch.arange(4.0)[:, None].repeat(1, 3), -torch.arange(4.0)[:, None].repeat(1, 3) - 1
    label = torch.tensor([[0.0, 1.0, 0.0],    # left
                          [0.0, 0.0, 1.0],    # right
                          [0.5, 0.5, 0.0],    # forward or left: the turning mass is kept, exchanged
                          [1.0, 0.0, 0.0]])   # forward only: no inverse
    weight = torch.ones(4)
    out = symmetric_swap(view, goal, label, weight, torch.ones(4, dtype=torch.bool), forward="drop")
    assert torch.equal(out.view, goal) and torch.equal(out.goal, view) and out.swapped.all()
    assert torch.equal(out.label[:3], torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    assert out.weight.tolist() == [1.0, 1.0, 1.0, 0.0]  # "drop": the forward-only sample leaves the loss
    kept = symmetric_swap(view, goal, label, weight, torch.ones(4, dtype=torch.bool), forward="unswapped")
    assert kept.swapped.tolist() == [True, True, True, False]  # "unswapped": it stays as it was
    assert torch.equal(kept.view[3], view[3]) and torch.equal(kept.label[3], label[3]) and kept.weight[3] == 1
    assert torch.equal(kept.view[:3], goal[:3]) and torch.equal(kept.label[:3], out.label[:3])
    none = symmetric_swap(view, goal, label, weight, torch.zeros(4, dtype=torch.bool))
    assert torch.equal(none.view, view) and torch.equal(none.label, label) and torch.equal(none.weight, weight)


def test_the_swap_works_on_pictures_and_on_time_major_batches() -> None:
    view, goal = torch.rand(3, 2, 4, SIZE, SIZE), torch.rand(3, 2, 4, SIZE, SIZE)
    label = torch.tensor([0.0, 1.0, 0.0]).repeat(3, 2, 1)
    draw = torch.tensor([[True, False]] * 3)
    out = symmetric_swap(view, goal, label, torch.ones(3, 2), draw)
    assert torch.equal(out.view[:, 0], goal[:, 0]) and torch.equal(out.view[:, 1], view[:, 1])
    assert torch.equal(out.label[:, 0], torch.tensor([0.0, 0.0, 1.0]).repeat(3, 1))


# -- the network -------------------------------------------------------------------------------------------------
def test_a_step_in_scene_a_leaves_scene_b_head_bitwise_unchanged() -> None:
    model = net()
    opt = torch.optim.Adam(model.parameters(), lr=0.01)
    view, goal = torch.rand(4, 4, SIZE, SIZE), torch.rand(4, 4, SIZE, SIZE)

    def step(scenes: torch.Tensor) -> None:
        out = model(view, goal, scenes, model.initial_state(4), torch.ones(4))
        loss = out.logits.logsumexp(-1).sum() + out.value.pow(2).sum()
        opt.zero_grad(set_to_none=False)  # zeros, not None: the guard must not rely on PyTorch's default
        loss.backward()
        clear_absent_heads(model, scenes)
        opt.step()

    step(torch.ones(4, dtype=torch.long))  # scene b first: Adam now has momentum for its head
    before_b = {k: v.clone() for k, v in model.heads[1].state_dict().items()}
    before_a = {k: v.clone() for k, v in model.heads[0].state_dict().items()}
    step(torch.zeros(4, dtype=torch.long))  # a step in scene a only
    assert all(torch.equal(before_b[k], v) for k, v in model.heads[1].state_dict().items())
    assert not all(torch.equal(before_a[k], v) for k, v in model.heads[0].state_dict().items())


def test_rows_are_routed_to_their_scene_head() -> None:
    model = net()
    view, goal = torch.rand(3, 4, SIZE, SIZE), torch.rand(3, 4, SIZE, SIZE)
    mixed = model(view, goal, torch.tensor([0, 1, 0]), model.initial_state(3), torch.ones(3))
    only_b = model(view, goal, torch.tensor([1, 1, 1]), model.initial_state(3), torch.ones(3))
    assert torch.allclose(mixed.logits[1], only_b.logits[1]) and not torch.allclose(mixed.logits[0], only_b.logits[0])
    with pytest.raises(EpisodeError, match="scene c has no head in this agent"):
        model.scene_index("c")


def test_the_lstm_state_is_reset_at_an_episode_start() -> None:
    model = net(head="lstm")
    view, goal, scenes = torch.rand(2, 4, SIZE, SIZE), torch.rand(2, 4, SIZE, SIZE), torch.tensor([0, 1])
    fresh = model(view, goal, scenes, model.initial_state(2), torch.ones(2))
    carried = torch.randn(2, 2, 6)
    reset = model(view, goal, scenes, carried, torch.zeros(2))  # masks 0: both rows start an episode
    kept = model(view, goal, scenes, carried, torch.ones(2))
    assert torch.equal(reset.logits, fresh.logits) and torch.equal(reset.state, fresh.state)
    assert not torch.allclose(kept.logits, fresh.logits)


def test_the_sequence_path_matches_a_step_by_step_loop_with_resets() -> None:
    model = net(head="lstm")
    t_len, n = 5, 3
    fused = torch.rand(t_len, n, 12)
    scenes = torch.tensor([[0, 1, 1]] * t_len)
    masks = torch.ones(t_len, n)
    masks[0] = 0
    masks[3, 1] = 0  # lane 1 starts a new episode at t = 3
    state0 = torch.randn(n, 2, 6)
    seq = model.heads_sequence(fused, scenes, state0, masks)
    state, logits = state0, []
    for t in range(t_len):
        out = model.heads_step(fused[t], scenes[t], state, masks[t])
        logits.append(out.logits)
        state = out.state
    assert torch.allclose(seq.logits, torch.stack(logits)) and torch.allclose(seq.state, state)


def test_the_batch_policy_starts_each_episode_from_a_fresh_state() -> None:
    from autonav.dsac.evaluate import DSACBatchPolicy
    from autonav.episodes import Episode

    model = net(head="lstm")
    obs = {"rgb": np.random.default_rng(0).integers(0, 255, (1, SIZE, SIZE, 3), dtype=np.uint8),
           "depth": np.random.default_rng(1).random((1, SIZE, SIZE, 1), dtype=np.float32),
           "imagegoal": np.random.default_rng(2).integers(0, 255, (1, SIZE, SIZE, 3), dtype=np.uint8),
           "imagegoal_depth": np.random.default_rng(3).random((1, SIZE, SIZE, 1), dtype=np.float32)}
    episode = Episode("e", "b", [0, 0, 0], [0, 0, 0, 1], [{"position": [1, 0, 0]}])
    policy = DSACBatchPolicy(model)
    policy.begin(1)
    policy.start_episode(0, episode)
    policy.act(obs)
    first_state = policy.state.clone()
    policy.act(obs)
    assert not torch.equal(policy.state, first_state)  # the state carries within an episode
    policy.start_episode(0, episode)
    policy.act(obs)
    assert torch.equal(policy.state, first_state)  # and restarts with the next one


# -- targets -------------------------------------------------------------------------------------------------
def test_a_target_inside_an_obstacle_is_one_config_error() -> None:
    from autonav.dsac.targets import resolve_targets

    sims = SceneSims(SIM)
    grid = sims("procgen/00000").grid
    blocked = np.argwhere(~grid.free)[0]
    x, y = grid.cell_to_world((int(blocked[0]), int(blocked[1])))
    with pytest.raises(ConfigError, match=r"dsac.targets\[0\]: target pose .* is inside an obstacle"):
        resolve_targets([0], 1, [TargetConfig(scene=0, x=x, y=y)], 0.0, 0, sims)
    with pytest.raises(ConfigError, match=r"targets\[0\].scene: scene 5 has no head"):
        DSACConfig(scenes=[0], targets=[TargetConfig(scene=5)])


def test_episodes_start_within_the_bounds_facing_a_whole_number_of_turns_from_the_target() -> None:
    from autonav.dsac.targets import draw_targets, target_episodes

    sims = SceneSims(SIM)
    sim = sims("procgen/00000")
    targets = draw_targets(sim, 2, np.random.default_rng(0), 0.75)
    episodes = target_episodes(targets, 4, 1.0, 2.5, np.random.default_rng(1), sims, "t")
    turn = math.radians(45.0)
    for ep in episodes:
        k = int(ep.info["dsac_target"])
        assert ep.goal_xy == targets[k].xy and 1.0 <= ep.info["geodesic_distance"] <= 2.5
        steps = (ep.start_yaw - targets[k].yaw) / turn
        assert abs(steps - round(steps)) < 1e-6


def test_new_targets_are_exactly_k_actions_away_at_another_place() -> None:
    from autonav.dsac.targets import draw_targets, new_targets, poses_at_steps

    sim = SceneSims(SIM)("procgen/00000")
    target = draw_targets(sim, 1, np.random.default_rng(0), 0.75)[0]
    for k in (1, 2, 4):
        found = new_targets(sim, target, k, 3, np.random.default_rng(k), min_separation=0.3)
        assert found
        def key(x: float, y: float, yaw: float) -> tuple[float, float, float]:
            return (round(x, 4), round(y, 4), round(yaw, 4))

        fewer = {key(p.x, p.y, p.yaw) for j in range(k) for p in poses_at_steps(sim, target.state, j)}
        exactly = {key(p.x, p.y, p.yaw) for p in poses_at_steps(sim, target.state, k)}
        for t in found:
            assert math.hypot(t.x - target.x, t.y - target.y) >= 0.3  # another place, not a turn on the spot
            assert key(t.x, t.y, t.yaw) in exactly and key(t.x, t.y, t.yaw) not in fewer


def test_the_goal_pictures_of_the_targets_are_what_the_env_shows() -> None:
    from autonav.dsac.targets import draw_targets, episode_to, goal_picture
    from autonav.dsac.config import DSACTaskConfig
    from autonav.envs import ImageNavEnv
    from autonav.sim.agent import AgentState

    sims = SceneSims(SIM)
    sim = sims("procgen/00000")
    target = draw_targets(sim, 1, np.random.default_rng(0), 0.75)[0]
    rgb, depth = goal_picture(sim, target)
    env = ImageNavEnv(DSACTaskConfig().env_config(SIM), split="train")
    x, y = sim.sample_navigable_point(np.random.default_rng(3))
    obs, _ = env.reset(options={"episode": episode_to(target, AgentState(x, y, 0.0), "e", sim, 0)})
    env.close()
    assert np.array_equal(obs["imagegoal"], rgb) and np.array_equal(obs["imagegoal_depth"], depth)


# -- DAgger --------------------------------------------------------------------------------------------------
def test_dagger_labels_come_from_the_expert_at_the_learners_poses() -> None:
    from autonav.dsac.config import DSACTaskConfig
    from autonav.dsac.dagger import collect, round_episodes
    from autonav.dsac.rollout import EnvPool
    from autonav.dsac.targets import draw_targets
    from autonav.sim.agent import AgentState
    from autonav.sim.expert import ShortestPathExpert

    sims = SceneSims(SIM)
    sim = sims("procgen/00000")
    targets = draw_targets(sim, 2, np.random.default_rng(0), 0.75)
    model = net(scenes=("procgen/00000",))
    episodes = round_episodes(targets, 3, 1.0, 3.0, seed=0, round_index=1, sims=sims)
    env_config = DSACTaskConfig(max_steps=30).env_config(SIM)
    pool = EnvPool(env_config, 2, 1)
    data = collect(model, episodes, [int(ep.info["dsac_target"]) for ep in episodes], pool, beta=0.0,
                   temperature=0.0, max_steps=15, seed=0, round_index=1)
    pool.close()
    assert len(data) == data.env_steps and len(data.outcomes) == 3
    disagreements = 0
    for i in range(len(data)):
        episode = episodes[int(data.episode[i])]
        pose = AgentState(*data.pose[i].tolist())
        expert = ShortestPathExpert(sim, episode.goal_xy, goal_radius=env_config.success_distance, with_stop=False)
        assert np.allclose(data.label[i].numpy(), expert.action_probs(pose))  # the expert's label at that pose
        disagreements += int(data.label[i, int(data.action[i])] == 0)  # the learner acted against it
        if int(data.step[i]) > 0:  # the pose is where the previous executed (learner's) action led
            prev, _ = sim.peek(AgentState(*data.pose[i - 1].tolist()), int(data.action[i - 1]))
            assert np.allclose([prev.x, prev.y, prev.yaw], data.pose[i].numpy())
        else:
            assert np.allclose(data.pose[i, :2].numpy(), episode.start_xy)
    assert disagreements > 0  # beta = 0: the untrained learner drove, so its poses are not the expert's path
    from autonav.dsac.model import GOAL_KEYS, VIEW_KEYS, images_of
    from autonav.dsac.targets import goal_picture

    with torch.no_grad():  # and every executed action is the learner's own argmax at that pose
        for i in range(len(data)):
            frame = sim.render_at(AgentState(*data.pose[i].tolist()))
            rgb, depth = goal_picture(sim, targets[int(data.target[i])])
            obs = {"rgb": frame.rgb, "depth": np.clip(frame.depth / SIM.far, 0, 1)[..., None].astype(np.float32),
                   "imagegoal": rgb, "imagegoal_depth": depth}
            out = model(images_of(obs, VIEW_KEYS), images_of(obs, GOAL_KEYS), torch.zeros(1, dtype=torch.long),
                        model.initial_state(1), torch.zeros(1))
            assert int(out.logits.argmax(-1)) == int(data.action[i])


def test_dagger_trainer_learns_and_resumes_exactly(tmp_path: Path) -> None:
    from autonav.dsac.config import DSACDaggerConfig, DSACTaskConfig
    from autonav.dsac.dagger import DaggerTrainer, collect, round_episodes
    from autonav.dsac.model import stored_images
    from autonav.dsac.rollout import EnvPool
    from autonav.dsac.targets import draw_targets, goal_picture

    sims = SceneSims(SIM)
    sim = sims("procgen/00000")
    targets = draw_targets(sim, 2, np.random.default_rng(0), 0.75)
    pictures = [goal_picture(sim, t) for t in targets]
    goals = stored_images(torch.from_numpy(np.stack([p[0] for p in pictures])),
                          torch.from_numpy(np.stack([p[1] for p in pictures])))
    episodes = round_episodes(targets, 2, 1.0, 3.0, seed=0, round_index=0, sims=sims)
    pool = EnvPool(DSACTaskConfig().env_config(SIM), 2, 1)
    for head in ("feedforward", "lstm"):
        data = collect(net(("procgen/00000",), head), episodes, [0, 1], pool, 1.0, 0.0, 10, 0, 0)
        cfg = DSACDaggerConfig(iterations=6, batch_size=8, chunk_len=4, lanes=2, checkpoint_every=3, log_every=3,
                               symmetry=True)
        whole = net(("procgen/00000",), head)
        DaggerTrainer(whole, data, goals, cfg, 0, tmp_path / f"{head}-whole").run()
        cut = net(("procgen/00000",), head)
        trainer = DaggerTrainer(cut, data, goals, cfg, 0, tmp_path / f"{head}-cut")
        calls = {"n": 0}
        step = trainer.step

        def killed() -> dict[str, float]:
            calls["n"] += 1
            if calls["n"] == 5:
                raise KeyboardInterrupt
            return step()

        trainer.step = killed  # type: ignore[method-assign]
        with pytest.raises(KeyboardInterrupt):
            trainer.run()
        resumed = net(("procgen/00000",), head)
        DaggerTrainer(resumed, data, goals, cfg, 0, tmp_path / f"{head}-cut").run()
        assert all(torch.equal(a, b) for a, b in zip(whole.state_dict().values(), resumed.state_dict().values()))


# -- checkpoints ----------------------------------------------------------------------------------------------
def test_a_checkpoint_of_another_kind_is_one_line(tmp_path: Path) -> None:
    from autonav.agents.random_actions import RandomAgent, save as save_random
    from autonav.dsac.agent import load_dsac_agent
    from autonav.dsac.dagger import DaggerTrainer, SampleSet
    from autonav.dsac.config import DSACDaggerConfig
    from autonav.utils.checkpoint import save_checkpoint

    other = tmp_path / "random.pt"
    save_random(other, RandomAgent(seed=0, task={}))
    with pytest.raises(CheckpointError, match="not a dsac agent .*another agent kind"):
        load_dsac_agent(other)
    from autonav.dsac.agent import fresh_agent
    from autonav.envs.task import TaskSpec

    with pytest.raises(CheckpointError, match="trunk_from: not a Stage 1 encoder checkpoint"):
        fresh_agent(baseline_architecture(4, SIZE), 16, [Target("procgen/00000", 1.0, 1.0, 0.0)], ["procgen/00000"],
                    DSACModelConfig(trunk_from=str(other)), TaskSpec(task="imagenav"), 1.0, 0)
    save_checkpoint(tmp_path / "train" / "checkpoint.pt", {"kind": "dsac-a2c", "iteration": 1})
    trainer = DaggerTrainer(net(), SampleSet.empty(SIZE, SIZE), torch.zeros(1, 4, SIZE, SIZE), DSACDaggerConfig(),
                            0, tmp_path / "train")
    with pytest.raises(CheckpointError, match="this run resumes only 'dsac-dagger'"):
        trainer.run()


# -- through the commands ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_retrain_then_eval_through_the_cli(inputs: tuple[Path, Path], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from autonav.cli import main
    from autonav.dsac.agent import load_dsac_agent

    arch, config = inputs
    doc = tiny(a2c__total_steps=12)
    config.write_text(yaml.safe_dump(doc))
    out = tmp_path / "run"
    assert main(["retrain", "--agent", "dsac", "--arch", str(arch), "--config", str(config), "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "stages run    dagger,a2c" in printed and (out / "dagger" / "agent.pt").is_file()
    agent = load_dsac_agent(out / "agent.pt")
    assert agent.stage == "a2c" and agent.scenes == ("procgen/00000",) and len(agent.targets) == 2
    rounds = json.loads((out / "dagger" / "validation.json").read_text())
    assert [r["round"] for r in rounds] == [1, 2] and rounds[1]["env_steps_total"] > rounds[0]["env_steps_total"]
    curve = json.loads((out / "a2c" / "validation.json").read_text())
    assert [v["env_steps"] for v in curve] == [6.0, 12.0]
    result = tmp_path / "eval.json"
    episodes = out / "episodes" / "eval.json.gz"
    assert main(["eval", "--checkpoint", str(out / "agent.pt"), "--episodes-file", str(episodes), "--split", "train",
                 "--workers", "0", "--out", str(result), "--no-progress"]) == 0
    report = json.loads(result.read_text())
    assert report["agent"] == "dsac" and report["num_episodes"] == 2
    assert set(report["path_length"]) >= {"steps", "expert_steps", "path_ratio"}
    assert all("expert_steps" in row and "path_ratio" in row for row in report["episodes"])
    assert "against the shortest path" in capsys.readouterr().out
    # an episode in a scene without a head (the default generated test episodes) is one line
    assert main(["eval", "--checkpoint", str(out / "agent.pt"), "--episodes", "2", "--workers", "0",
                 "--out", str(tmp_path / "e2.json"), "--no-progress"]) == 2
    assert "has no head in this agent" in one_line_error(capsys)
    # a target inside an obstacle is one line, and the folder is left as it was
    doc["dsac"]["targets"] = [{"scene": 0, "x": -100.0, "y": -100.0, "yaw": 0.0}]
    config.write_text(yaml.safe_dump(doc))
    assert main(["retrain", "--agent", "dsac", "--arch", str(arch), "--config", str(config),
                 "--out", str(tmp_path / "bad"), "--no-progress"]) == 2
    assert "is inside an obstacle" in one_line_error(capsys) and not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_an_interrupted_dagger_stage_resumes_to_the_same_agent(inputs: tuple[Path, Path], tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from autonav.dsac import dagger
    from autonav.dsac.agent import load_dsac_agent
    from autonav.dsac.stages import run_dsac_retrain
    from autonav.experiment import ExperimentConfig
    from autonav.config import from_dict

    arch = baseline_architecture(4, SIZE)
    config = from_dict(ExperimentConfig, tiny())
    run_dsac_retrain(arch, config, tmp_path / "whole", progress=False)
    real_step = dagger.DaggerTrainer.step
    calls = {"n": 0}

    def dies_in_round_two(self: dagger.DaggerTrainer) -> dict[str, float]:
        calls["n"] += 1
        if calls["n"] == 4 + 3:  # round 1 has 4 updates; die after the third of round 2 (its checkpoint at 2)
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(dagger.DaggerTrainer, "step", dies_in_round_two)
    with pytest.raises(KeyboardInterrupt):
        run_dsac_retrain(arch, config, tmp_path / "cut", progress=False)
    assert (tmp_path / "cut" / "dagger" / "round_02" / "data" / "samples.pt").is_file()
    collected = (tmp_path / "cut" / "dagger" / "round_02" / "data" / "samples.pt").stat().st_mtime_ns
    monkeypatch.setattr(dagger.DaggerTrainer, "step", real_step)
    with pytest.raises(ConfigError, match="stage dagger was interrupted; pass --resume"):
        run_dsac_retrain(arch, config, tmp_path / "cut", progress=False)
    run_dsac_retrain(arch, config, tmp_path / "cut", resume=True, progress=False)
    assert (tmp_path / "cut" / "dagger" / "round_02" / "data" / "samples.pt").stat().st_mtime_ns == collected
    whole, cut = load_dsac_agent(tmp_path / "whole" / "agent.pt"), load_dsac_agent(tmp_path / "cut" / "agent.pt")
    assert all(torch.equal(a, b) for a, b in zip(whole.model.state_dict().values(), cut.model.state_dict().values()))
    assert whole.provenance["validation"] == cut.provenance["validation"]


@pytest.mark.slow
def test_a2c_trains_from_the_target_driven_reward_and_resumes(tmp_path: Path) -> None:
    from autonav.dsac.a2c import A2CTrainer, TargetEnv, make_envs
    from autonav.dsac.config import DSACA2CConfig, DSACTaskConfig
    from autonav.dsac.targets import draw_targets

    sims = SceneSims(SIM)
    targets = draw_targets(sims("procgen/00000"), 2, np.random.default_rng(0), 0.75)
    env_config = DSACTaskConfig(max_steps=4).env_config(SIM)
    env = TargetEnv(env_config, targets, ["procgen/00000"], [1], 0.3, 1.0, 10.0, -0.01, seed=0)
    obs, _ = env.reset()
    assert obs["target"] == 1 and obs["scene"] == 0
    rewards = []
    for _ in range(4):
        obs, reward, terminated, truncated, info = env.step(0)
        rewards.append((reward, info["success"]))
        if terminated or truncated:
            break
    env.close()
    assert all(math.isclose(r, 9.99 if s else -0.01) for r, s in rewards)
    cfg = DSACA2CConfig(total_steps=24, num_envs=2, num_steps=3, validate_every=2, checkpoint_every=2, log_every=2)
    model = net(("procgen/00000",), "lstm")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    envs = make_envs(env_config, targets, ["procgen/00000"], cfg, 0.3, 2.0, seed=0)
    trainer = A2CTrainer(model, envs, cfg, tmp_path, validate=lambda _: {"spl": 0.0})
    result = trainer.run()
    envs.close()
    assert result["updates"] == 4 and result["env_steps"] == 24
    assert [v["env_steps"] for v in trainer.loop.validations] == [12.0, 24.0]
    assert not all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    longer = dataclasses.replace(cfg, total_steps=36)
    envs = make_envs(env_config, targets, ["procgen/00000"], longer, 0.3, 2.0, seed=0)
    again = A2CTrainer(model, envs, longer, tmp_path)
    assert again.run()["env_steps"] == 36 and again.loop.iteration == 6  # continued from update 4
    envs.close()


# -- the benchmark's statistics ----------------------------------------------------------------------------------
def test_convergence_counts_the_env_steps_to_the_reference_final_both_ways() -> None:
    from autonav.bench.dsac import convergence, paired, steps_to_reach

    a2c = [{"env_steps": 1000.0, "steps": 180.0}, {"env_steps": 2000.0, "steps": 120.0},
           {"env_steps": 3000.0, "steps": 130.0}]
    dagger = [{"env_steps": 50.0, "steps": 150.0}, {"env_steps": 100.0, "steps": 60.0}, {"env_steps": 150.0,
                                                                                       "steps": 20.0}]
    assert steps_to_reach(a2c, 130.0) == 2000.0 and steps_to_reach(a2c, 100.0) is None
    c = convergence({"a2c": a2c, "dagger": dagger})["dagger"]
    assert c["reference_final"] == 130.0 and c["steps_to_reference_final"] == 100.0
    assert c["reference_steps_to_its_final"] == 2000.0 and c["ratio"] == 20.0
    assert c["reference_reaches_final"] is False and c["reference_budget"] == 3000.0
    a = [{"episode_id": "x", "success": 0.0}, {"episode_id": "y", "success": 1.0}]
    b = [{"episode_id": "y", "success": 1.0}, {"episode_id": "x", "success": 1.0}]
    assert sorted(paired(a, b, "success")) == [0.0, 1.0]


def test_the_grid_scores_both_symmetry_settings_on_the_same_new_target_episodes() -> None:
    from autonav.bench.dsac import TrialSpec, grid_episodes
    from autonav.config import from_dict
    from autonav.dsac.agent import fresh_agent
    from autonav.envs.task import TaskSpec
    from autonav.experiment import ExperimentConfig
    from autonav.dsac.targets import resolve_targets

    config = from_dict(ExperimentConfig, tiny())
    targets = resolve_targets([0], 2, [], 0.75, config.seed, SceneSims(config.sim))
    agent = fresh_agent(baseline_architecture(4, SIZE), 16, targets, ["procgen/00000"], DSACModelConfig(),
                        TaskSpec.from_env_config(config.dsac.task.env_config(config.sim)), 1.0, 0)
    spec = TrialSpec("grid", "dagger", 1, "", (), ("dagger",), "", 2, 3, 1, (1, 2))
    first, again = grid_episodes(agent, config, spec), grid_episodes(agent, config, spec)
    assert [e.to_dict() for e in first[2]] == [e.to_dict() for e in again[2]] and len(first[1]) == 3
    for ep in first[1]:  # one action from the trained target it was drawn from: a forward move, not a turn
        base = targets[int(ep.episode_id.split("-")[1]) % len(targets)]
        assert 0.3 <= math.hypot(ep.goal_xy[0] - base.x, ep.goal_xy[1] - base.y) <= 0.5 + 1e-6


def test_the_kind_is_registered_with_its_stages_and_a_frozen_trunk_stays_put(tmp_path: Path) -> None:
    from autonav.agents import get_agent_kind, kind_of_checkpoint
    from autonav.dsac.agent import fresh_agent, load_dsac_agent, save_dsac_agent
    from autonav.dsac.config import STAGES, DSACDaggerConfig
    from autonav.dsac.dagger import DaggerTrainer, SampleSet
    from autonav.envs.task import TaskSpec
    from autonav.utils.checkpoint import save_checkpoint

    assert get_agent_kind("dsac").stages == STAGES == ("dagger", "a2c")
    arch = baseline_architecture(4, SIZE)
    encoder = tmp_path / "encoder.pt"
    donor = build_encoder(arch, 16)
    save_checkpoint(encoder, {"model": donor.state_dict()})
    targets = [Target("procgen/00000", 1.0, 1.0, 0.0)]
    task = TaskSpec.from_env_config(DSACConfig().task.env_config(SIM))
    agent = fresh_agent(arch, 16, targets, ["procgen/00000"], DSACModelConfig(trunk="frozen", trunk_from=str(encoder),
                                                                             fusion_dim=8, hidden_dim=4), task, 1.0, 0)
    assert all(torch.equal(a, b) for a, b in zip(donor.state_dict().values(), agent.model.trunk.state_dict().values()))
    n = 6
    data = SampleSet(torch.randint(0, 255, (n, SIZE, SIZE, 3), dtype=torch.uint8), torch.rand(n, SIZE, SIZE, 1).half(),
                     torch.tensor([[0.0, 1.0, 0.0]] * n), torch.zeros(n, dtype=torch.long),
                     torch.zeros(n, dtype=torch.long), torch.zeros(n, dtype=torch.long), torch.arange(n),
                     torch.zeros(n, 3, dtype=torch.float64), torch.zeros(n, dtype=torch.long),
                     outcomes=[{"success": 0.0, "steps": float(n), "spl": 0.0, "expert_share": 1.0}])
    head_before = agent.model.heads[0].policy.weight.clone()
    DaggerTrainer(agent.model, data, torch.rand(1, 4, SIZE, SIZE), DSACDaggerConfig(iterations=3, batch_size=4),
                  0, tmp_path / "train").run()
    assert all(torch.equal(a, b) for a, b in zip(donor.state_dict().values(), agent.model.trunk.state_dict().values()))
    assert not torch.equal(head_before, agent.model.heads[0].policy.weight)
    save_dsac_agent(tmp_path / "agent.pt", agent)
    from autonav.utils.checkpoint import load_checkpoint

    assert kind_of_checkpoint(load_checkpoint(tmp_path / "agent.pt"), "agent.pt").name == "dsac"
    again = load_dsac_agent(tmp_path / "agent.pt")
    assert again.model.frozen_trunk and again.targets == targets
    with pytest.raises(ConfigError, match="--stages: dsac.a2c.total_steps is 0"):
        from autonav.dsac.stages import parse_dsac_stages

        parse_dsac_stages("dagger,a2c", DSACConfig())
