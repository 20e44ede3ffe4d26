"""Recurrent PPO: GAE by hand, hidden state across episode boundaries, env-minibatch replay, frozen encoder,
a learning check on a toy corridor, and checkpoint + resume. Tiny sizes throughout (8x8 frames)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecEnvWrapper

from autonav.config import from_dict
from autonav.errors import CheckpointError, ConfigError
from autonav.policy import NO_ACTION, POINTGOAL_DIM, POINTGOAL_KEY, Agent, RecurrentPolicy
from autonav.rl import (
    CHECKPOINT_NAME,
    PPOConfig,
    Rollout,
    RolloutCollector,
    compute_gae,
    env_minibatches,
    make_optimizer,
    ppo_update,
    train_ppo,
)
from autonav.utils.checkpoint import load_checkpoint
from stand_ins import TinyEncoder

SIZE = 8


# ---------------------------------------------------------------------- toys
def _obs_space() -> spaces.Dict:
    return spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8),
            "depth": spaces.Box(0.0, 1.0, (SIZE, SIZE, 1), np.float32),
            POINTGOAL_KEY: spaces.Box(-np.inf, np.inf, (2,), np.float32),
        }
    )


class FixedLengthEnv(gym.Env):
    """Random Dict observations; every episode ends after exactly ``length`` steps, terminated or truncated."""

    def __init__(self, length: int, truncate: bool = False) -> None:
        self.length, self.truncate = length, truncate
        self.observation_space = _obs_space()
        self.action_space = spaces.Discrete(3)
        self._t = 0

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "rgb": self.np_random.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8),
            "depth": self.np_random.random((SIZE, SIZE, 1), dtype=np.float32),
            POINTGOAL_KEY: self.np_random.normal(size=2).astype(np.float32),
        }

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        self._t += 1
        end = self._t >= self.length
        terminated, truncated = end and not self.truncate, end and self.truncate
        return self._obs(), float(action == 0), terminated, truncated, {"success": float(terminated), "spl": 0.5}


class CorridorEnv(gym.Env):
    """A 1-D corridor: action 0 steps towards the goal, 1 away, 2 stays. Reward as AN-Eq. 1 (progress,
    slack, bonus); the observations say where the goal is (distance sensor, brightness of the frames)."""

    def __init__(self, length: int = 4, max_steps: int = 12) -> None:
        self.length, self.max_steps = length, max_steps
        self.observation_space = _obs_space()
        self.action_space = spaces.Discrete(3)
        self._d = self._t = self._start = 0

    def _obs(self) -> dict[str, np.ndarray]:
        level = self._d / self.length
        return {
            "rgb": np.full((SIZE, SIZE, 3), int(255 * level), dtype=np.uint8),
            "depth": np.full((SIZE, SIZE, 1), level, dtype=np.float32),
            POINTGOAL_KEY: np.array([self._d, 0.0], dtype=np.float32),
        }

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._d = self._start = int(self.np_random.integers(1, self.length + 1))
        self._t = 0
        return self._obs(), {"success": 0.0, "spl": 0.0}

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        previous = self._d
        self._d = int(np.clip(self._d + {0: -1, 1: 1, 2: 0}[int(action)], 0, self.length))
        self._t += 1
        success = self._d == 0
        reward = previous - self._d - 0.01 + (1.0 if success else 0.0)
        info = {"success": float(success), "spl": self._start / self._t if success else 0.0}
        return self._obs(), reward, success, not success and self._t >= self.max_steps, info


class RecordInfos(VecEnvWrapper):
    """Keeps every step's infos, to check what the collector did with them."""

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.history: list[list[dict]] = []

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.history.append(infos)
        return obs, rewards, dones, infos


class RecordingWriter:
    """The one SummaryWriter method the trainer uses, recorded."""

    def __init__(self) -> None:
        self.scalars: list[tuple[str, float, int]] = []

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.scalars.append((tag, float(value), int(step)))


def make_agent(seed: int = 0, hidden: int = 16) -> Agent:
    torch.manual_seed(seed)
    policy = RecurrentPolicy(8, POINTGOAL_DIM, 3, hidden_size=hidden, goal_embed_dim=8, action_embed_dim=4)
    return Agent(TinyEncoder(), policy, freeze_encoder=True)


def collect(agent: Agent, envs: list[gym.Env], num_steps: int, seed: int = 0) -> tuple[RolloutCollector, RecordInfos]:
    venv = RecordInfos(DummyVecEnv([lambda e=e: e for e in envs]))
    collector = RolloutCollector(agent, venv, num_steps, torch.Generator().manual_seed(seed))
    collector.reset(seed=seed)
    return collector, venv


# ---------------------------------------------------------------------- GAE
def test_gae_hand_computed_with_done_and_truncation() -> None:
    # gamma = lambda = 0.5. Env 0: its episode ends after step 1 (masks[2] = 0). Env 1: truncated after
    # step 0 with V(terminal obs) = 4 (bootstrap), and its episode ends again after the last step.
    rewards = torch.tensor([[1.0, 1.0], [2.0, 0.0], [3.0, 0.0]])
    values = torch.tensor([[0.5, 1.0], [1.0, 1.0], [1.5, 1.0]])
    masks = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    bootstrap = torch.tensor([[0.0, 4.0], [0.0, 0.0], [0.0, 0.0]])
    last_value, last_mask = torch.tensor([2.0, 2.0]), torch.tensor([1.0, 0.0])
    out = compute_gae(rewards, values, masks, last_value, last_mask, 0.5, 0.5, bootstrap=bootstrap)
    # env 0: t2 delta = 3 + .5*2 - 1.5 = 2.5 | t1 delta = 2 - 1 = 1 (cut) | t0 delta = 1 + .5*1 - .5 = 1, A = 1 + .25*1
    # env 1: t2 delta = 0 - 1 = -1 (cut)     | t1 delta = 0 + .5*1 - 1 = -.5, A = -.5 + .25*-1 | t0 = 1 + .5*4 - 1 (cut)
    expected = torch.tensor([[1.25, 2.0], [1.0, -0.75], [2.5, -1.0]])
    torch.testing.assert_close(out.advantages, expected)
    torch.testing.assert_close(out.returns, expected + values)
    without = compute_gae(rewards, values, masks, last_value, last_mask, 0.5, 0.5)
    assert without.advantages[0, 1] == pytest.approx(0.0)  # no bootstrap: 1 - 1


def test_gae_lambda_one_is_discounted_return() -> None:
    gen = torch.Generator().manual_seed(0)
    rewards, values = torch.rand(5, 3, generator=gen), torch.rand(5, 3, generator=gen)
    last = torch.rand(3, generator=gen)
    out = compute_gae(rewards, values, torch.ones(5, 3), last, torch.ones(3), 0.9, 1.0)
    expected = torch.stack(
        [sum(0.9**k * rewards[t + k] for k in range(5 - t)) + 0.9 ** (5 - t) * last for t in range(5)]
    )
    torch.testing.assert_close(out.returns, expected)


# ---------------------------------------------------------------------- rollouts
@pytest.mark.parametrize("vec", ["dummy", "subproc"])
def test_sb3_vecenv_maps_truncated_to_timelimit_info(vec: str) -> None:
    fns = [lambda: FixedLengthEnv(2, truncate=True), lambda: FixedLengthEnv(2, truncate=False)]
    venv = DummyVecEnv(fns) if vec == "dummy" else SubprocVecEnv(fns, start_method="fork")
    try:
        venv.reset()
        venv.step(np.zeros(2, dtype=np.int64))
        _, _, dones, infos = venv.step(np.zeros(2, dtype=np.int64))
    finally:
        venv.close()
    assert dones.tolist() == [True, True]
    assert infos[0]["TimeLimit.truncated"] is True and infos[1]["TimeLimit.truncated"] is False
    assert set(infos[0]["terminal_observation"]) == {"rgb", "depth", POINTGOAL_KEY}


def _replay_steps(agent: Agent, rollout: Rollout) -> list[torch.Tensor]:
    """Step-by-step replay from hidden0; checks each stored step and returns the state after each step."""
    h, states = rollout.hidden0, []
    for t in range(rollout.num_steps):
        out = agent.policy.forward_step(
            rollout.features[t], rollout.goals[t], rollout.prev_actions[t], h, rollout.masks[t]
        )
        log_probs = torch.log_softmax(out.logits, -1).gather(-1, rollout.actions[t, :, None]).squeeze(-1)
        torch.testing.assert_close(log_probs, rollout.log_probs[t])
        torch.testing.assert_close(out.value, rollout.values[t])
        h = out.hidden
        states.append(h)
    return states


@torch.no_grad()
def test_rollout_resets_hidden_state_at_episode_boundaries() -> None:
    agent = make_agent()
    # env 0 terminates every 3 steps (ends at t = 2 and t = 5 = T - 1), env 1 is truncated after 4, env 2 runs on.
    envs = [FixedLengthEnv(3), FixedLengthEnv(4, truncate=True), FixedLengthEnv(100)]
    collector, venv = collect(agent, envs, num_steps=6)
    rollout, episodes = collector.collect()

    expected_masks = torch.ones(6, 3)
    expected_masks[0] = 0.0
    expected_masks[3, 0] = expected_masks[4, 1] = 0.0
    assert torch.equal(rollout.masks, expected_masks)
    assert (rollout.prev_actions[rollout.masks == 0] == NO_ACTION).all()
    assert (rollout.prev_actions[1:][rollout.masks[1:] == 1] == rollout.actions[:-1][rollout.masks[1:] == 1]).all()
    ended = sorted((e.length, e.truncated, e.success) for e in episodes)
    assert ended == [(3, False, 1.0), (3, False, 1.0), (4, True, 0.0)]

    states = _replay_steps(agent, rollout)
    # The env that finished at t = 2 enters t = 3 from a zero state: feeding zeros with mask 1 gives the
    # stored output, while carrying the old state (mask 1) would not.
    t = 3
    zero = agent.policy.initial_hidden(1)
    args = (rollout.features[t, :1], rollout.goals[t, :1], rollout.prev_actions[t, :1])
    fresh = agent.policy.forward_step(*args, zero, torch.ones(1))
    carried = agent.policy.forward_step(*args, states[t - 1][:, :1], torch.ones(1))
    torch.testing.assert_close(fresh.value, rollout.values[t, :1], rtol=0, atol=1e-6)  # batch of 1 vs 3: ulps
    assert (carried.value - rollout.values[t, :1]).abs().item() > 1e-4

    # Env 0 finished at the rollout's last step: the carried state is zero and the next rollout starts there.
    assert rollout.last_mask.tolist() == [0.0, 1.0, 1.0]
    assert (collector.hidden[:, 0] == 0).all() and (collector.hidden[:, 1:] != 0).any()
    nxt, _ = collector.collect()
    assert (nxt.hidden0[:, 0] == 0).all()
    torch.testing.assert_close(nxt.hidden0[:, 1:], states[-1][:, 1:])
    assert nxt.masks[0].tolist() == [0.0, 1.0, 1.0]
    assert len(venv.history) == 12


@torch.no_grad()
def test_truncation_bootstrap_uses_terminal_observation_and_episode_state() -> None:
    agent = make_agent()
    envs = [FixedLengthEnv(3), FixedLengthEnv(4, truncate=True)]
    collector, venv = collect(agent, envs, num_steps=6)
    rollout, _ = collector.collect()
    states = _replay_steps(agent, rollout)
    t = 3  # env 1 is truncated by its step limit at step 3; env 0's terminations get no bootstrap
    expected_bootstrap = torch.zeros(6, 2)
    terminal = venv.history[t][1]["terminal_observation"]
    feature = agent.features(terminal)
    goal = agent.goal_fn(terminal, torch.device("cpu"))
    value = agent.policy.forward_step(feature, goal, rollout.actions[t, 1:], states[t][:, 1:], torch.ones(1)).value
    expected_bootstrap[t, 1] = value[0]
    torch.testing.assert_close(rollout.bootstrap, expected_bootstrap, rtol=0, atol=0)
    assert rollout.bootstrap[t, 1] != 0


# ---------------------------------------------------------------------- PPO update
def test_env_minibatches_partition_every_env_once() -> None:
    rng = np.random.default_rng(0)
    for n in range(1, 8):
        for k in range(1, n + 1):
            parts = env_minibatches(n, k, rng)
            assert len(parts) == k
            assert sorted(np.concatenate(parts).tolist()) == list(range(n))
            assert max(map(len, parts)) - min(map(len, parts)) <= 1
    orders = {tuple(np.concatenate(env_minibatches(6, 3, rng)).tolist()) for _ in range(10)}
    assert len(orders) > 1  # shuffled
    with pytest.raises(ValueError, match="num_minibatches"):
        env_minibatches(2, 3, rng)


def test_update_replays_whole_env_sequences_each_epoch_once() -> None:
    agent = make_agent()
    envs = [FixedLengthEnv(3), FixedLengthEnv(4, truncate=True)] + [FixedLengthEnv(n) for n in (5, 2, 7)]
    collector, _ = collect(agent, envs, num_steps=8)
    rollout, _ = collector.collect()

    # With unchanged weights, replaying any env subset from its stored start state reproduces the rollout.
    for idx in ([0, 2], [1, 3, 4], [4]):
        mb = rollout.select_envs(idx)
        new = agent.policy.evaluate_actions(mb.features, mb.goals, mb.prev_actions, mb.hidden0, mb.masks, mb.actions)
        torch.testing.assert_close(new.log_prob, rollout.log_probs[:, idx], rtol=0, atol=1e-6)
        torch.testing.assert_close(new.value, rollout.values[:, idx], rtol=0, atol=1e-6)

    seen: list[list[int]] = []
    original = agent.policy.evaluate_actions

    def spy(features: torch.Tensor, *args: Any) -> Any:
        assert features.shape[0] == rollout.num_steps  # whole sequences, never a slice of time
        first = rollout.features[0]  # unique per env: identifies which envs this minibatch holds
        seen.append([int(torch.nonzero((first == f).all(-1))[0]) for f in features[0]])
        return original(features, *args)

    agent.policy.evaluate_actions = spy  # type: ignore[method-assign]
    gae = compute_gae(rollout.rewards, rollout.values, rollout.masks, rollout.last_value, rollout.last_mask, 0.99, 0.95)
    config = PPOConfig(num_epochs=3, num_minibatches=2)
    optimizer = make_optimizer(agent.policy, config)
    stats = ppo_update(agent.policy, optimizer, rollout, gae.advantages, gae.returns, config, np.random.default_rng(0))
    assert len(seen) == 6
    for epoch in range(3):
        assert sorted(seen[2 * epoch] + seen[2 * epoch + 1]) == [0, 1, 2, 3, 4]
    assert {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance"} <= set(stats)


def test_first_minibatch_has_unit_ratio() -> None:
    agent = make_agent()
    collector, _ = collect(agent, [FixedLengthEnv(3), FixedLengthEnv(5)], num_steps=6)
    rollout, _ = collector.collect()
    gae = compute_gae(rollout.rewards, rollout.values, rollout.masks, rollout.last_value, rollout.last_mask, 0.99, 0.95)
    config = PPOConfig(num_epochs=1, num_minibatches=1)
    stats = ppo_update(
        agent.policy, make_optimizer(agent.policy, config), rollout, gae.advantages, gae.returns, config,
        np.random.default_rng(0),
    )
    assert abs(stats["approx_kl"]) < 1e-6 and stats["clip_fraction"] == 0.0


# ---------------------------------------------------------------------- trainer
def _corridor_venv(n: int = 4) -> DummyVecEnv:
    return DummyVecEnv([lambda: CorridorEnv() for _ in range(n)])


@torch.no_grad()
def _reward_rate(agent: Agent, seed: int) -> float:
    collector = RolloutCollector(agent, _corridor_venv(), 48, torch.Generator().manual_seed(seed))
    collector.reset(seed=seed)
    rollout, _ = collector.collect()
    return float(rollout.rewards.mean())


class _CountingVecEnv(VecEnvWrapper):
    """Counts resets and the steps on which some env was truncated (each costs one terminal-frame encode)."""

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.resets = 0
        self.truncated_steps = 0

    def reset(self) -> Any:
        self.resets += 1
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.truncated_steps += int(any(d and i.get("TimeLimit.truncated", False) for d, i in zip(dones, infos)))
        return obs, rewards, dones, infos


def test_frozen_encoder_stays_bitwise_and_cnn_runs_only_in_rollouts(tmp_path: Path) -> None:
    agent = make_agent()
    agent.encoder.train()  # train() mode would update BatchNorm statistics if the trainer let it
    before = {k: v.clone() for k, v in agent.encoder.state_dict().items()}
    policy_before = [p.detach().clone() for p in agent.policy.parameters()]
    calls = {"n": 0}
    agent.encoder.register_forward_hook(lambda *_: calls.__setitem__("n", calls["n"] + 1))
    optimizer = make_optimizer(agent.policy, PPOConfig())
    encoder_ids = {id(p) for p in agent.encoder.parameters()}
    assert not encoder_ids & {id(p) for g in optimizer.param_groups for p in g["params"]}

    config = PPOConfig(num_steps=5, num_epochs=2, num_minibatches=2, lr=1e-2)
    writer = RecordingWriter()
    venv = _CountingVecEnv(_corridor_venv(2))
    result = train_ppo(agent, venv, config, total_steps=20, out_dir=tmp_path, writer=writer, progress=False)
    assert result["updates"] == 2 and result["global_step"] == 20
    for tag in ("losses/policy_loss", "losses/value_loss", "losses/entropy", "ppo/approx_kl", "ppo/clip_fraction",
                "ppo/explained_variance"):
        assert [step for t, _, step in writer.scalars if t == tag] == [10, 20]
    after = agent.encoder.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert all(p.grad is None for p in agent.encoder.parameters())
    assert agent.encoder.training  # mode restored
    assert any(not torch.equal(a, b) for a, b in zip(policy_before, agent.policy.parameters()))
    # Each observation is encoded once: 1 per reset + 5 per update (the last one also serves the bootstrap
    # value and the next rollout), + 1 per step where some env was truncated; never in the update.
    assert venv.resets >= 1
    assert calls["n"] == venv.resets + 2 * 5 + venv.truncated_steps


def test_ppo_learns_corridor(tmp_path: Path) -> None:
    agent = make_agent(seed=1, hidden=32)
    before = _reward_rate(agent, seed=123)
    config = PPOConfig(num_steps=16, num_epochs=4, num_minibatches=2, lr=3e-3, checkpoint_interval=100)
    result = train_ppo(agent, _corridor_venv(), config, total_steps=4 * 16 * 25, out_dir=tmp_path, progress=False)
    after = _reward_rate(agent, seed=123)
    assert after > before + 0.3, (before, after)
    assert result["success"] > 0.5 and 0.0 < result["spl"] <= 1.0
    assert np.isfinite(result["stats"]["explained_variance"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_train_ppo_on_cuda(tmp_path: Path) -> None:
    agent = make_agent().cuda()
    config = PPOConfig(num_steps=6, num_epochs=1, num_minibatches=2)
    result = train_ppo(agent, _corridor_venv(2), config, total_steps=24, out_dir=tmp_path, progress=False)
    assert result["updates"] == 2 and np.isfinite(result["stats"]["policy_loss"])


def test_checkpoint_and_resume_continue(tmp_path: Path) -> None:
    config = PPOConfig(num_steps=4, num_epochs=1, num_minibatches=1, checkpoint_interval=1)
    agent = make_agent()
    first = train_ppo(agent, _corridor_venv(2), config, total_steps=8, out_dir=tmp_path, progress=False)
    assert first["updates"] == 1
    ckpt = load_checkpoint(tmp_path / CHECKPOINT_NAME)
    assert ckpt["update"] == 1 and ckpt["global_step"] == 8
    with pytest.raises(CheckpointError, match="resume=True"):
        train_ppo(make_agent(), _corridor_venv(2), config, total_steps=24, out_dir=tmp_path, progress=False)

    resumed = make_agent(seed=5)  # different initial policy weights, same encoder weights
    resumed.encoder.load_state_dict(agent.encoder.state_dict())
    seen: list[int] = []
    original = ppo_update

    import autonav.rl.trainer as trainer_module

    def spy(policy: RecurrentPolicy, optimizer: torch.optim.Optimizer, *args: Any) -> dict[str, float]:
        if not seen:  # the first update after resume starts from the checkpoint's weights and Adam state
            for name, value in policy.state_dict().items():
                assert torch.equal(value, ckpt["policy"][name])
            assert int(optimizer.state_dict()["state"][0]["step"]) == 1
        seen.append(1)
        return original(policy, optimizer, *args)

    trainer_module.ppo_update = spy  # type: ignore[assignment]
    try:
        second = train_ppo(
            resumed, _corridor_venv(2), config, total_steps=24, out_dir=tmp_path, resume=True, progress=False
        )
    finally:
        trainer_module.ppo_update = original  # type: ignore[assignment]
    assert len(seen) == 2 and second["updates"] == 3 and second["global_step"] == 24
    assert load_checkpoint(tmp_path / CHECKPOINT_NAME)["update"] == 3

    other = make_agent(seed=9)  # a different frozen encoder: its features are not what the policy learned on
    with pytest.raises(CheckpointError, match="different frozen encoder"):
        train_ppo(other, _corridor_venv(2), config, total_steps=32, out_dir=tmp_path, resume=True, progress=False)


def test_ppo_config_validation() -> None:
    assert from_dict(PPOConfig, {"num_steps": 8, "target_kl": None}).num_steps == 8
    with pytest.raises(ConfigError, match="gamma"):
        from_dict(PPOConfig, {"gamma": 1.5})
    with pytest.raises(ConfigError, match="num_epochs"):
        from_dict(PPOConfig, {"num_epochs": 0})
    agent = Agent(TinyEncoder(), make_agent().policy, freeze_encoder=False)
    with pytest.raises(ValueError, match="freeze_encoder"):
        train_ppo(agent, _corridor_venv(1), PPOConfig(), total_steps=1, out_dir="unused", progress=False)


def test_critic_warmup_trains_the_value_head_alone(tmp_path: Path) -> None:
    agent = make_agent(seed=2)
    before = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    config = PPOConfig(num_steps=8, num_epochs=1, num_minibatches=2, critic_warmup_updates=3, checkpoint_interval=1)
    seen: list[dict[str, torch.Tensor]] = []
    original = ppo_update

    import autonav.rl.trainer as trainer_module

    def spy(policy: RecurrentPolicy, *args: Any) -> dict[str, float]:
        seen.append({k: v.clone() for k, v in policy.state_dict().items()})
        return original(policy, *args)

    trainer_module.ppo_update = spy  # type: ignore[assignment]
    try:
        result = train_ppo(agent, _corridor_venv(2), config, total_steps=16, out_dir=tmp_path, progress=False)
    finally:
        trainer_module.ppo_update = original  # type: ignore[assignment]
    assert result["warmup_updates"] == 3 and len(seen) == 1
    warmed = seen[0]  # the weights the first policy update started from
    for name, value in before.items():
        if name.startswith("critic."):
            assert not torch.equal(value, warmed[name]), f"{name} did not learn in the warm-up"
        else:
            assert torch.equal(value, warmed[name]), f"{name} changed during the critic warm-up"
    assert load_checkpoint(tmp_path / CHECKPOINT_NAME)["warmup_updates"] == 3


def test_validation_callback_does_not_change_the_training(tmp_path: Path) -> None:
    config = PPOConfig(num_steps=6, num_epochs=2, num_minibatches=2, checkpoint_interval=4)

    def validate(agent: Agent, calls: list[int]) -> Any:
        def callback(update: int, global_step: int) -> None:
            calls.append(update)
            _reward_rate(agent, seed=99)  # a closed-loop evaluation on envs of its own, as the retrain's
        return callback

    weights = []
    for every in (1, 8):
        agent, calls = make_agent(seed=4), []
        train_ppo(agent, _corridor_venv(2), config, total_steps=12 * 9, out_dir=tmp_path / str(every),
                  progress=False, callback=validate(agent, calls), callback_every=every)
        assert calls == (list(range(1, 10)) if every == 1 else [8, 9])
        weights.append(agent.policy.state_dict())
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_resume_from_a_checkpoint_is_bitwise_an_uninterrupted_run(tmp_path: Path) -> None:
    config = PPOConfig(num_steps=5, num_epochs=2, num_minibatches=2, checkpoint_interval=2, critic_warmup_updates=1)
    straight = make_agent(seed=3)
    train_ppo(straight, _corridor_venv(2), config, total_steps=10 * 6, out_dir=tmp_path / "a", progress=False)

    interrupted = make_agent(seed=3)
    train_ppo(interrupted, _corridor_venv(2), config, total_steps=10 * 4, out_dir=tmp_path / "b", progress=False)
    resumed = make_agent(seed=7)  # other initial weights: everything must come from the checkpoint
    resumed.encoder.load_state_dict(straight.encoder.state_dict())
    train_ppo(resumed, _corridor_venv(2), config, total_steps=10 * 6, out_dir=tmp_path / "b", resume=True,
              progress=False)
    a, b = straight.policy.state_dict(), resumed.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


class CallLog(VecEnvWrapper):
    """Logs ``(name, step_async | step_wait)`` into a shared list, to see how the collector interleaves groups."""

    def __init__(self, venv: VecEnv, name: str, log: list[tuple[str, str]]) -> None:
        super().__init__(venv)
        self.name, self.log = name, log

    def reset(self) -> Any:
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        self.log.append((self.name, "step_async"))
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        self.log.append((self.name, "step_wait"))
        return self.venv.step_wait()


def _mixed_envs() -> list[gym.Env]:
    """Terminations, truncations (with bootstrap values) and random observations, four envs."""
    return [FixedLengthEnv(3, truncate=True), CorridorEnv(max_steps=5), FixedLengthEnv(2), FixedLengthEnv(4, True)]


@torch.no_grad()
def test_env_groups_give_the_rollout_of_one_vector_env() -> None:
    # A near-deterministic actor (action 0 with probability 1 - 1e-20): the groups' separate random draws
    # cannot differ from the single env's, so every field of the rollout must agree.
    agent = make_agent()
    agent.encoder.eval()  # as train_ppo runs it: BatchNorm in training mode would mix the envs of a batch
    agent.policy.actor.weight.zero_()
    agent.policy.actor.bias.copy_(torch.tensor([50.0, 0.0, 0.0]))
    single = RolloutCollector(agent, DummyVecEnv([lambda e=e: e for e in _mixed_envs()]), 7,
                              torch.Generator().manual_seed(0))
    envs = _mixed_envs()
    log: list[tuple[str, str]] = []
    groups = [CallLog(DummyVecEnv([lambda e=e: e for e in envs[:2]]), "a", log),
              CallLog(DummyVecEnv([lambda e=e: e for e in envs[2:]]), "b", log)]
    grouped = RolloutCollector(agent, groups, 7, torch.Generator().manual_seed(0))
    assert grouped.num_envs == 4
    single.reset(seed=3)
    grouped.reset(seed=3)
    for _ in range(2):  # the second rollout continues the first one's episodes
        one, episodes_one = single.collect()
        two, episodes_two = grouped.collect()
        for name in ("features", "goals", "prev_actions", "masks", "actions", "rewards", "last_mask"):
            assert torch.equal(getattr(one, name), getattr(two, name)), name
        # batch-size ulps (the GRU and heads at batch 4 against 2 x 2; 4.5e-8 in hidden0 on an AMD EPYC)
        for name in ("log_probs", "values", "bootstrap", "last_value", "hidden0"):
            torch.testing.assert_close(getattr(one, name), getattr(two, name), rtol=0, atol=1e-6)
        assert (one.bootstrap != 0).any()  # truncations were bootstrapped in both
        assert sorted(episodes_one) == sorted(episodes_two)
    # Pipelined: group b's actions go out before group a's results are awaited, at every step.
    first = log[:4]
    assert first == [("a", "step_async"), ("b", "step_async"), ("a", "step_wait"), ("a", "step_async")]


def test_an_agent_with_one_shared_memory_refuses_env_groups() -> None:
    agent = make_agent()
    agent.pipelines = False  # what TopologicalAgent declares
    groups = [DummyVecEnv([lambda: FixedLengthEnv(3)]), DummyVecEnv([lambda: FixedLengthEnv(3)])]
    with pytest.raises(ValueError, match="cannot act on 2 env groups"):
        RolloutCollector(agent, groups, 4)
    RolloutCollector(agent, groups[:1], 4)  # one group is fine
