"""The goal-reached head (issue 29, item 2): labels from geodesic distance, its training, the STOP rule, its
place in agent.pt; and the goal picture going through the same F_vis as the view (one siamese encoder)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from autonav.config import from_dict
from autonav.envs import ImageNavEnv
from autonav.experiment import ExperimentConfig
from autonav.policy import RGBD, observations_to_image
from autonav.search_space import Architecture, baseline_architecture
from autonav.sim.agent import Action
from autonav.sim.simulator import Simulator
from autonav.topological.agent import goal_images
from autonav.topological.checkpoint import build_agent, load_topological_agent, save_topological_agent
from autonav.topological.demos import MultiGoalDemoConfig, collect_multigoal_demos, load_multigoal_demos
from autonav.topological.goal_head import (
    GoalHead,
    GoalHeadConfig,
    choose_action,
    fit_agent_goal_head,
    goal_labels,
    head_inputs,
)
from autonav.topological.imitation import encode_multigoal_demos
from autonav.topological.navigation import NavigationConfig
from tests.test_topological_agent import SIZE, TINY_TOPOLOGICAL

RADIUS = 1.0


def tiny_config() -> ExperimentConfig:
    return from_dict(ExperimentConfig, copy.deepcopy(TINY_TOPOLOGICAL))


def tiny_arch() -> Architecture:
    return baseline_architecture(4, SIZE)


def tiny_agent(memory: bool = True):
    torch.manual_seed(0)
    nav = NavigationConfig(hidden_dim=16, gcn_layers=2, heads=2, actor_dim=16, hidden_size=16, max_time=64,
                           use_memory=memory)
    return build_agent(tiny_arch(), tiny_arch() if memory else None, 32, 8 if memory else 0, 16 if memory else 0,
                       8, 4, 0.6, nav).eval()


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory):
    config = tiny_config()
    cfg = MultiGoalDemoConfig(demos=2, scenes=1, goals_per_demo=2, bands=["easy"], workers=0, demos_per_shard=2,
                              max_steps_per_goal=40, seed=0)
    store = collect_multigoal_demos(cfg, config.sim, tmp_path_factory.mktemp("demos") / "store", progress=False)
    return config, load_multigoal_demos(store.root)


def test_labels_follow_the_geodesic_distance(demos) -> None:
    config, demo_set = demos
    checked = positives = 0
    for demo in demo_set.demos:
        sim = Simulator(demo.scene, config.sim)
        labels = goal_labels(demo.geodesic, RADIUS)
        for t in range(len(demo)):
            goal = demo.goal_poses[int(demo.goal_index[t])]
            d = sim.geodesic_distance((float(demo.poses[t, 0]), float(demo.poses[t, 1])),
                                      (float(goal[0]), float(goal[1])))
            if abs(d - RADIUS) > 1e-3:  # the stored distance is float32
                assert labels[t].item() == float(d < RADIUS), (t, d)
                checked += 1
            positives += int(labels[t].item())
        assert labels[demo.actions == int(Action.STOP)].eq(1).all()  # the expert stops inside the radius
    assert checked > 10 and 0 < positives < checked
    assert goal_labels([0.99, 1.0, 1.01], 1.0).tolist() == [1.0, 0.0, 0.0]  # strict, as ImageNav's success


def test_head_trains_on_the_demonstrations_and_is_kept_in_agent_pt(demos, tmp_path: Path) -> None:
    config, demo_set = demos
    agent = tiny_agent()
    encoded = encode_multigoal_demos(agent, demo_set)
    report = fit_agent_goal_head(agent, encoded, [d.geodesic for d in demo_set.demos], RADIUS,
                                 GoalHeadConfig(iterations=300, batch_size=64, lr=3e-3), seed=0)
    assert 0 < report["positives"] < 0.5 and report["balanced_accuracy"] > 0.75
    assert not any(p.requires_grad for p in agent.goal_head.parameters())
    agent.stop_rule, agent.stop_threshold = "goal_head", 0.7

    from autonav.agents import topological as kind

    ckpt = kind.build(tiny_arch(), config)
    ckpt.agent = agent
    ckpt.feature_dim = 32
    save_topological_agent(tmp_path / "agent.pt", ckpt)
    loaded = load_topological_agent(tmp_path / "agent.pt").agent
    assert loaded.stop_rule == "goal_head" and loaded.stop_threshold == 0.7
    for a, b in zip(agent.goal_head.state_dict().values(), loaded.goal_head.state_dict().values()):
        assert torch.equal(a, b)


def test_goal_head_stop_rule() -> None:
    logits = torch.tensor([[0.0, 1.0, 0.5, 9.0], [2.0, 1.0, 0.5, 9.0]])
    action = choose_action(logits, torch.tensor([0.9, 0.2]), 0.5, deterministic=True)
    assert action.tolist() == [int(Action.STOP), int(Action.MOVE_FORWARD)]  # STOP only from the head
    sampled = choose_action(logits.repeat(50, 1), torch.zeros(100), 0.5, deterministic=False,
                            generator=torch.Generator().manual_seed(0))
    assert int(Action.STOP) not in sampled.tolist()


def _obs(config: ExperimentConfig) -> dict:
    env = ImageNavEnv(config.topological.task.env_config(config.sim), "val")
    try:
        obs, _ = env.reset(seed=1)
    finally:
        env.close()
    return {k: np.asarray(v)[None] for k, v in obs.items()}


def test_goal_goes_through_the_same_f_vis_as_the_view() -> None:
    """One siamese F_vis: the goal feature in the policy's context is F_vis(goal picture) - the very module
    that encodes the view, called on both - and no raw pixels enter the context; with the encoder
    trainable, a loss on the view-goal comparison sends gradient into the shared weights from both inputs."""
    config = tiny_config()
    agent = tiny_agent()
    obs = _obs(config)
    calls: list[tuple[int, ...]] = []
    hook = agent.encoder["vis"].register_forward_hook(lambda m, args, out: calls.append(tuple(args[0].shape)))
    try:
        _, context = agent.encode_step(obs, torch.zeros(1))
    finally:
        hook.remove()
    assert len(calls) == 2  # the view, then the goal, through one module
    view = observations_to_image(obs, RGBD)
    goal = goal_images(obs)
    assert calls[0] == calls[1] == tuple(view.shape)
    s_goal = context[:, : agent.policy.feature_dim]
    torch.testing.assert_close(s_goal, agent.encoder["vis"](goal).feature)
    assert agent.policy.context_dim < goal[0].numel()  # features and the memory, not pixels

    vis = copy.deepcopy(agent.encoder["vis"]).requires_grad_(True)
    head = GoalHead(agent.policy.feature_dim, 0, 8)
    for which in ("view", "goal"):
        vis.zero_grad()
        s_t = vis(view).feature
        s_g = vis(goal).feature
        logit = head(s_t if which == "view" else s_t.detach(), s_g if which == "goal" else s_g.detach())
        logit.sum().backward()
        grads = [p.grad for p in vis.parameters() if p.grad is not None]
        assert grads and any(float(g.abs().sum()) > 0 for g in grads), which


def test_head_inputs_use_the_localisation_signal_when_there_is_one() -> None:
    agent = tiny_agent()
    s, e = torch.randn(3, 32), torch.nn.functional.normalize(torch.randn(3, 8), dim=-1)
    args = head_inputs(agent, s, s.flip(0), e, e.flip(0))
    assert args[4] is not None and args[4].shape == (3,)
    torch.testing.assert_close(args[4], agent.localization.pair_logits(e, e.flip(0)))
    head = GoalHead(32, 8, 4)
    assert head(*args).shape == (3,)
    memoryless = tiny_agent(memory=False)
    assert head_inputs(memoryless, s, s, torch.zeros(3, 0), torch.zeros(3, 0))[2:] == (None, None, None)
