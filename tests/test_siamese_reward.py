"""Issue 30: the siamese-reward agent kind (seed siamese-reward-mapless-navigation).

The contrastive loss against a hand-computed value; pair labels against the simulator's geodesic distance
and its exact view geometry; the reward wrapper (r = 1/d̂ within the threshold, 0 beyond it, the pointgoal
never reaching the policy); SB3's DQN save/load round trip and the agent.pt export; resume of both stages;
one-line errors for a bad threshold, a backbone with the wrong input channels and an SCNN whose embedding
does not fit the DQN's wrapper; and a whole retrain -> eval through the commands.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from autonav.cli import main
from autonav.errors import CheckpointError, ConfigError
from autonav.siamese.config import DqnConfig, ImageSetConfig, PairLabelConfig, RewardModelConfig, ScnnConfig
from autonav.siamese.geometry import CameraView, same_place, seen_fraction, view_overlap
from autonav.siamese.networks import contrastive_loss, pair_distance
from autonav.sim.agent import AgentState
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import scene_seeds
from tests.stand_ins import one_line_error

SIM = SimConfig(width=32, height=32)

TINY = {
    "seed": 0,
    "sim": {"width": 32, "height": 32},
    "siamese": {
        "scnn": {"epochs": 2, "images": {"images": 24, "scenes": 2}, "validation": {"images": 16, "scenes": 1,
                                                                                   "split": "val"},
                 "log_every": 5, "checkpoint_every": 10},
        "dqn": {"steps": 120, "learning_starts": 20, "buffer_size": 300, "checkpoint_every": 60},
        "task": {"max_steps": 25, "scenes": 2, "episodes": 6},
        "validation": {"episodes": 2, "episodes_per_scene": 1},
    },
}


def write_config(path: Path, **changes: Any) -> Path:
    """TINY with ``changes`` (dotted keys) as a YAML file."""
    document = json.loads(json.dumps(TINY))
    for key, value in changes.items():
        node = document
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    path.write_text(yaml.safe_dump(document))
    return path


@pytest.fixture(scope="module")
def arch_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from autonav.search_space import baseline_architecture, save_architecture

    path = tmp_path_factory.mktemp("arch") / "splitnet.json"
    save_architecture(baseline_architecture(4, 32), path, feature_dim=32)
    return path


@pytest.fixture(scope="module")
def images() -> Any:
    from autonav.siamese.images import collect_image_set

    return collect_image_set(ImageSetConfig(images=12, scenes=1, group_size=6), SIM, seed=3)


# -- the contrastive loss -----------------------------------------------------------------------------------
def test_contrastive_loss_matches_a_hand_computed_value() -> None:
    # D = 0.5 similar: 0.5^2 / 2 = 0.125; D = 0.3 dissimilar: (1 - 0.3)^2 / 2 = 0.245; D = 1.5 dissimilar,
    # beyond the margin: 0. Mean (0.125 + 0.245 + 0) / 3.
    loss = contrastive_loss(torch.tensor([0.5, 0.3, 1.5]), torch.tensor([0, 1, 1]), margin=1.0)
    assert float(loss) == pytest.approx((0.125 + 0.245) / 3, abs=1e-7)
    # The margin scales the push: with m = 2 the far pair costs (2 - 1.5)^2 / 2 = 0.125.
    loss = contrastive_loss(torch.tensor([1.5]), torch.tensor([1]), margin=2.0)
    assert float(loss) == pytest.approx(0.125)
    # SR-Eq. 2 with the text's Euclidean norm: |(3, 4)| = 5.
    d = pair_distance(torch.tensor([[3.0, 0.0], [1.0, 1.0]]), torch.tensor([[0.0, 4.0], [1.0, 1.0]]))
    assert d[0].item() == pytest.approx(5.0) and d[1].item() == pytest.approx(0.0, abs=1e-5)


def test_seed_networks_have_the_seed_shapes() -> None:
    from autonav.siamese.networks import QValues, build_scnn, q_spec, scnn_spec

    spec = scnn_spec("seed", 3, (32, 32))
    assert spec["embed_dim"] == 8 * 12 * 12  # Table 2 at 32x32: 32 -> pool 16 -> two valid 3x3 convs -> 12
    convs = [m for m in build_scnn(spec).branch.features if isinstance(m, torch.nn.Conv2d)]
    assert [m.out_channels for m in convs] == [16, 32, 16, 8] and [m.kernel_size for m in convs] == [(3, 3)] * 4
    q = QValues(q_spec("seed", 3, (32, 32), 3))
    assert q.q_net[0].in_features == 32768 and q.q_net[0].out_features == 3  # Table 3's linear layer


# -- pair labels against the simulator ------------------------------------------------------------------------
def test_turning_in_place_keeps_exactly_the_columns_still_in_view() -> None:
    """Same eye, yaw turned by 30 degrees: A's pixels that B sees are those whose ray stays in B's 90-degree
    FOV; no depth test can fail (the same surfaces), so the geometry must give that fraction exactly."""
    sim = Simulator(scene_seeds("train", 1)[0], SIM)
    x, y = sim.sample_navigable_point(np.random.default_rng(0))
    a, b = AgentState(x, y, 0.2), AgentState(x, y, 0.2 + math.radians(30))
    view_a, view_b = CameraView(a, sim.render_at(a).depth), CameraView(b, sim.render_at(b).depth)
    columns = np.degrees(np.arctan((np.arange(32) + 0.5 - 16) / 16))  # ray azimuth, right of the axis
    expected = float(np.mean(np.abs(-columns - 30) < 45))  # right is clockwise: azimuth -angle in yaw terms
    assert seen_fraction(view_a, view_b, SIM, 0.1) == pytest.approx(expected, abs=1.5 / 32)
    assert seen_fraction(view_a, view_a, SIM, 0.1) == 1.0
    back = AgentState(x, y, 0.2 + math.pi)
    assert view_overlap(view_a, CameraView(back, sim.render_at(back).depth), SIM) == 0.0
    sim.close()


def test_a_nearer_surface_hides_what_lies_behind_it() -> None:
    pose = AgentState(0.0, 0.0, 0.0)
    far, near = np.full((8, 8), 5.0, np.float32), np.full((8, 8), 2.0, np.float32)
    assert seen_fraction(CameraView(pose, far), CameraView(pose, near), SIM, 0.1) == 0.0  # a wall at 2 m
    assert seen_fraction(CameraView(pose, near), CameraView(pose, far), SIM, 0.1) == 1.0  # in front: seen


def test_pair_labels_are_the_simulators_geodesic_and_visibility(images: Any) -> None:
    rule = PairLabelConfig(radius=1.5, min_overlap=0.3)
    labels = images.labels(rule)
    sims: dict[int, Simulator] = {}
    checked = similar = 0
    for i in range(len(images)):
        for j in range(i + 1, len(images)):
            scene = int(images.scenes[i])
            if scene != int(images.scenes[j]):
                assert labels[i, j] == 1
                continue
            sim = sims.setdefault(scene, Simulator(scene, SIM))
            pa, pb = (AgentState(*images.poses[k]) for k in (i, j))
            geodesic = min(sim.geodesic_distance(pa.position, pb.position),
                           sim.geodesic_distance(pb.position, pa.position))
            overlap = view_overlap(CameraView(pa, sim.render_at(pa).depth), CameraView(pb, sim.render_at(pb).depth),
                                   SIM, rule.depth_tolerance)
            assert images.geodesic[i, j] == pytest.approx(geodesic, abs=1e-9)
            assert images.overlap[i, j] == pytest.approx(overlap, abs=1e-12)
            assert labels[i, j] == (0 if same_place(geodesic, overlap, rule.radius, rule.min_overlap) else 1)
            checked += 1
            similar += int(labels[i, j] == 0)
    for sim in sims.values():
        sim.close()
    assert checked > 0 and 0 < similar < checked  # both labels occur


def test_pair_sampler_is_balanced_and_replays_by_iteration(images: Any) -> None:
    from autonav.siamese.images import PairSampler

    rule = PairLabelConfig(radius=1.5, min_overlap=0.3)
    sampler = PairSampler(images, rule, seed=1)
    pairs, y = sampler.batch(7, 6)
    assert list(y) == [0, 1, 0, 1, 0, 1]
    labels = images.labels(rule)
    assert all(labels[a, b] == t for (a, b), t in zip(pairs, y))
    again, _ = PairSampler(images, rule, seed=1).batch(7, 6)
    assert np.array_equal(pairs, again)
    with pytest.raises(ConfigError, match="no two of the"):
        PairSampler(images, PairLabelConfig(radius=0.01, min_overlap=1.0), seed=1)


# -- the reward wrapper ---------------------------------------------------------------------------------------
class ScriptedDistance:
    """A distance model that returns given values in turn (the wrapper's arithmetic alone)."""

    name, threshold = "scripted", 0.6

    def __init__(self, values: list[float]) -> None:
        self.values = list(values)

    def begin(self, env: gym.Env, obs: dict[str, Any]) -> None:
        pass

    def distance(self, env: gym.Env, obs: dict[str, Any], info: dict[str, Any]) -> float:
        return self.values.pop(0)


def _imagenav(max_steps: int = 6, depth: bool = False) -> gym.Env:
    from autonav.siamese.config import ShortEpisodeConfig
    from autonav.siamese.dqn import task_env_config
    from autonav.siamese.episodes import short_episodes
    from autonav.envs import ImageNavEnv

    task = ShortEpisodeConfig(max_steps=max_steps, success_distance=0.3)
    episodes = short_episodes("train", 2, 0, 1.0, 3.0, 2, SIM)
    return ImageNavEnv(task_env_config(SIM, task, depth), "train", episodes)


def test_reward_is_one_over_distance_within_the_threshold_and_zero_beyond() -> None:
    from autonav.siamese.reward import SiameseRewardEnv

    config = RewardModelConfig(threshold=0.6, max_reward=10.0, success_reward=0.0)
    env = SiameseRewardEnv(_imagenav(), ScriptedDistance([0.5, 0.6, 0.61, 3.0, 0.01, float("nan")]), config)
    env.reset(seed=0)
    rewards = [env.step(1)[1] for _ in range(6)]  # turning: never a success
    assert rewards == pytest.approx([2.0, 1 / 0.6, 0.0, 0.0, 10.0, 0.0])  # 0.01 is capped at max_reward
    env.close()


def test_success_step_adds_the_success_reward() -> None:
    from autonav.siamese.reward import OracleDistance, SiameseRewardEnv, success_reward

    assert success_reward(RewardModelConfig(max_reward=10.0), steps_left=7) == 70.0
    assert success_reward(RewardModelConfig(success_reward=3.0), steps_left=7) == 3.0
    env = SiameseRewardEnv(_imagenav(max_steps=400), OracleDistance(), RewardModelConfig(success_reward=5.0))
    env.reset(seed=0)
    inner = env.unwrapped
    from autonav.sim.expert import ShortestPathExpert

    expert = ShortestPathExpert(inner.sim, inner.current_episode.goal_xy, goal_radius=0.3)
    for _ in range(400):
        _, reward, terminated, truncated, info = env.step(min(expert.action(inner.sim.state), 2))
        if terminated or truncated:
            break
    assert terminated and info["success"] and info["reward_model"] == "oracle"
    assert reward == pytest.approx(5.0 + 1.0 / max(info["distance_to_goal"], 0.1))
    env.close()


def test_the_policy_sees_images_only_never_the_pointgoal() -> None:
    from autonav.siamese.reward import SiameseRewardEnv, pack_observation

    inner = _imagenav()
    env = SiameseRewardEnv(inner, ScriptedDistance([0.1] * 10), RewardModelConfig())
    assert env.observation_space == gym.spaces.Box(0, 255, (6, 32, 32), np.uint8)
    obs, _ = env.reset(seed=0)
    raw = inner._observe()
    assert np.array_equal(obs[:3], raw["rgb"].transpose(2, 0, 1))
    assert np.array_equal(obs[3:], raw["imagegoal"].transpose(2, 0, 1))
    # Whatever else the inner env observed - a GPS+compass goal, depth - leaves the policy's input unchanged.
    extra = {**raw, "pointgoal_with_gps_compass": np.array([1.5, 0.3], np.float32)}
    assert np.array_equal(pack_observation(extra, "rgb"), pack_observation(raw, "rgb"))
    assert env.step(0)[0].shape == (6, 32, 32)
    env.close()
    with pytest.raises(ConfigError, match="use_stop"):
        from autonav.envs import ImageNavConfig, ImageNavEnv

        SiameseRewardEnv(ImageNavEnv(ImageNavConfig(sim=SIM)), ScriptedDistance([]), RewardModelConfig())


def test_learned_distance_is_the_scnns_dissimilarity_of_view_and_goal() -> None:
    from autonav.siamese.networks import build_scnn, images_to_input, scnn_spec
    from autonav.siamese.reward import LearnedDistance, SiameseRewardEnv

    torch.manual_seed(0)
    spec = scnn_spec("seed", 3, (32, 32))
    net = build_scnn(spec)
    env = SiameseRewardEnv(_imagenav(), LearnedDistance(net, spec, 0.6, (32, 32), "rgb"), RewardModelConfig())
    env.reset(seed=0)
    _, reward, _, _, info = env.step(1)
    raw = env.unwrapped._observe()
    with torch.no_grad():
        expected = float(net(images_to_input(raw["rgb"][None]), images_to_input(raw["imagegoal"][None]))[0])
    assert info["distance"] == pytest.approx(expected, rel=1e-5)
    assert reward == pytest.approx(1.0 / max(expected, 0.1) if expected <= 0.6 else 0.0)
    env.close()


# -- SB3 DQN: save / load, the agent file, resume -------------------------------------------------------------
def _dqn(steps: int = 40) -> tuple[Any, Any, dict[str, Any]]:
    from autonav.siamese.dqn import make_dqn
    from autonav.siamese.networks import q_spec
    from autonav.siamese.reward import OracleDistance, SiameseRewardEnv

    env = SiameseRewardEnv(_imagenav(max_steps=15), OracleDistance(), RewardModelConfig())
    spec = q_spec("seed", 3, (32, 32), 3)
    model = make_dqn(env, DqnConfig(steps=steps, learning_starts=10, buffer_size=100), spec, seed=0, max_steps=15)
    return model, env, spec


def test_sb3_dqn_save_load_round_trip_and_the_agent_file(tmp_path: Path) -> None:
    from stable_baselines3 import DQN

    from autonav.siamese.agent import SiameseAgent, load_siamese_agent, save_siamese_agent

    model, env, spec = _dqn()
    model.learn(40)
    obs, _ = env.reset(seed=1)
    batch = torch.as_tensor(obs[None])
    with torch.no_grad():
        expected = model.q_net(model.q_net.obs_to_tensor(obs)[0]).numpy()
    model.save(tmp_path / "dqn.zip")
    loaded = DQN.load(tmp_path / "dqn.zip", env=env, device="cpu")
    with torch.no_grad():
        assert np.array_equal(loaded.q_net(loaded.q_net.obs_to_tensor(obs)[0]).numpy(), expected)
    assert loaded.predict(obs, deterministic=True)[0] == model.predict(obs, deterministic=True)[0]
    agent = SiameseAgent(task={}, q_spec=spec, q_state=model.q_net.state_dict(), reward={"mode": "oracle"}, epsilon=0.0)
    save_siamese_agent(tmp_path / "agent.pt", agent)
    policy = load_siamese_agent(tmp_path / "agent.pt").policy()
    raw = env.unwrapped._observe()
    assert np.allclose(policy.q_values(raw).numpy(), expected[0], atol=1e-6)
    assert torch.equal(torch.as_tensor(obs), batch[0])
    env.close()
    with pytest.raises(CheckpointError, match="do not fit its spec"):
        bad = SiameseAgent(task={}, q_spec={**spec, "image_size": [48, 48]}, q_state=model.q_net.state_dict(),
                           reward={}, epsilon=0.0)
        save_siamese_agent(tmp_path / "bad.pt", bad)
        load_siamese_agent(tmp_path / "bad.pt")


def test_dqn_training_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    from autonav.siamese.dqn import train_dqn
    from autonav.utils.checkpoint import load_checkpoint

    path = tmp_path / "checkpoint.pt"
    model, env, _ = _dqn()
    train_dqn(model, 40, path, every=20, progress=False)
    saved = load_checkpoint(path)
    assert saved["num_timesteps"] == 40 and saved["buffer"]["pos"] == 40
    env.close()
    model, env, _ = _dqn()  # a new process: fresh model, same checkpoint
    log = train_dqn(model, 60, path, every=20, progress=False)
    assert model.num_timesteps == 60 and model.replay_buffer.pos == 60
    assert np.array_equal(model.replay_buffer.observations[:40], saved["buffer"]["observations"].numpy()[:40])
    assert len(log) >= len(saved["log"])
    env.close()


def test_scnn_training_resumes_to_the_same_weights(tmp_path: Path, images: Any) -> None:
    from autonav.siamese.networks import build_scnn, scnn_spec
    from autonav.siamese.scnn import ScnnTrainer

    config = ScnnConfig(epochs=4, checkpoint_every=6, log_every=3, labels=PairLabelConfig(radius=1.5, min_overlap=0.3))
    spec = scnn_spec("seed", 3, (32, 32))

    def trainer(out: Path) -> ScnnTrainer:
        torch.manual_seed(0)
        return ScnnTrainer(build_scnn(spec), images, config, SIM.far, 0, out, progress=False)

    whole = trainer(tmp_path / "whole")
    whole.run()
    part = trainer(tmp_path / "part")
    part.loop.total = 12  # stop early, as a kill after the checkpoint at 12 would
    part.run()
    resumed = trainer(tmp_path / "part")
    resumed.run()
    assert resumed.loop.iteration == whole.loop.iteration == 24
    for a, b in zip(whole.net.state_dict().values(), resumed.net.state_dict().values()):
        assert torch.equal(a, b)
    assert resumed.loop.history == whole.loop.history


# -- the commands ---------------------------------------------------------------------------------------------
def test_a_threshold_outside_zero_to_infinity_is_one_line(tmp_path: Path, arch_file: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    for value in (0, -0.5, float("inf")):
        config = write_config(tmp_path / "bad.yaml", **{"siamese.reward.threshold": value})
        assert main(["retrain", "--agent", "siamese-reward", "--arch", str(arch_file), "--config", str(config),
                     "--out", str(tmp_path / "run")]) == 2
        assert "siamese.reward.threshold: expected a dissimilarity threshold in (0, inf)" in one_line_error(capsys)
    from autonav.siamese.config import check_threshold

    with pytest.raises(ConfigError):
        check_threshold(float("nan"))
    assert not (tmp_path / "run").exists()


def test_a_backbone_with_the_wrong_input_channels_is_one_line(tmp_path: Path, arch_file: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    config = write_config(tmp_path / "arch.yaml", **{"siamese.scnn.backbone": "arch"})  # RGB SCNN, RGB-D arch
    assert main(["retrain", "--agent", "siamese-reward", "--arch", str(arch_file), "--config", str(config),
                 "--out", str(tmp_path / "run")]) == 2
    err = one_line_error(capsys)
    assert "in_channels: the SCNN reads 3-channel images (RGB)" in err and "takes 4" in err
    config = write_config(tmp_path / "q.yaml", **{"siamese.dqn.backbone": "arch"})
    assert main(["retrain", "--agent", "siamese-reward", "--arch", str(arch_file), "--config", str(config),
                 "--out", str(tmp_path / "run")]) == 2
    assert "the Q-network reads 3-channel images" in one_line_error(capsys)


def test_an_scnn_whose_embedding_does_not_fit_the_wrapper_is_one_line(tmp_path: Path, arch_file: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from autonav.siamese.networks import build_scnn, scnn_spec
    from autonav.siamese.scnn import save_scnn

    spec = scnn_spec("seed", 3, (48, 48))  # trained on 48x48 frames: 8 x 20 x 20 values
    save_scnn(tmp_path / "scnn48.pt", build_scnn(spec), spec, {})
    config = write_config(tmp_path / "c.yaml")
    assert main(["retrain", "--agent", "siamese-reward", "--arch", str(arch_file), "--config", str(config),
                 "--out", str(tmp_path / "run"), "--scnn-from", str(tmp_path / "scnn48.pt"), "--no-progress"]) == 2
    err = one_line_error(capsys)
    assert "embedding size mismatch" in err and "3200 values" in err and "1152" in err


@pytest.mark.slow
def test_retrain_resumes_by_stage_and_evaluates_through_the_commands(tmp_path: Path, arch_file: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    config = write_config(tmp_path / "tiny.yaml")
    out = tmp_path / "run"
    base = ["retrain", "--agent", "siamese-reward", "--arch", str(arch_file), "--config", str(config),
            "--out", str(out), "--no-progress"]
    assert main([*base, "--stages", "dqn"]) == 2
    assert "stage dqn needs the trained SCNN" in one_line_error(capsys)
    assert main([*base, "--stages", "scnn"]) == 0
    assert (out / "scnn" / "scnn.pt").is_file() and not (out / "agent.pt").exists()
    assert main([*base, "--stages", "scnn"]) == 2
    assert "already complete" in one_line_error(capsys)
    assert main([*base, "--resume"]) == 0  # scnn skipped, dqn run
    printed = capsys.readouterr().out
    assert "skipped, complete: scnn" in printed and "reached       dqn" in printed
    summary = json.loads((out / "retrain_summary.json").read_text())
    assert summary["dqn"]["steps"] == 120 and set(summary["scnn"]["validation"]) >= {"accuracy@0.6", "rho_within_5m"}
    by_epsilon = summary["dqn"]["validation_by_epsilon"]  # eval_epsilon: null -> chosen on the val episodes
    assert set(by_epsilon) == {"0", "0.1", "0.2", "0.3"} and summary["dqn"]["epsilon"] in (0.0, 0.1, 0.2, 0.3)
    best = max(by_epsilon.values(), key=lambda row: row["spl"])["spl"]
    assert by_epsilon[f"{summary['dqn']['epsilon']:g}"]["spl"] == best
    assert main(["retrain", "--agent", "gru", "--arch", str(arch_file), "--config", str(config), "--out", str(out),
                 "--resume"]) == 2
    assert "siamese-reward agent's retrain, not a gru one" in one_line_error(capsys)
    report = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(out / "agent.pt"), "--episodes", "2", "--workers", "0", "--maps", "1",
                 "--out", str(report), "--no-progress", "--epsilon", "0.5"]) == 0
    document = json.loads(report.read_text())
    assert document["agent"] == "siamese-reward" and document["num_episodes"] == 2
    assert document["epsilon"] == 0.5 and document["reward"]["mode"] == "learned"
    assert main(["eval", "--checkpoint", str(out / "agent.pt"), "--episodes", "1", "--out", str(tmp_path / "x.json"),
                 "--max-nodes", "5"]) == 2
    assert "--max-nodes: only for topological agents" in one_line_error(capsys)
    oracle = tmp_path / "oracle"
    assert main(["retrain", "--agent", "siamese-reward", "--oracle-reward", "--arch", str(arch_file), "--config",
                 str(config), "--out", str(oracle), "--no-progress"]) == 0
    assert not (oracle / "scnn").exists() and (oracle / "agent.pt").is_file()


def test_the_registry_names_the_kinds_stages() -> None:
    from autonav.agents import get_agent_kind, kind_of_checkpoint
    from autonav.siamese.agent import FORMAT
    from autonav.siamese.config import STAGES

    kind = get_agent_kind("siamese-reward")
    assert kind.stages == STAGES == ("scnn", "dqn")
    assert kind_of_checkpoint({"format": FORMAT}, "agent.pt") is kind
