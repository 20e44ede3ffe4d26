"""The BC -> RL recipe of issue 27: critic-only phase, PIRLNav's two learning-rate schedules, the KL leash."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import torch

from autonav.config import ConfigValueError
from autonav.retrain.config import RetrainPPOConfig
from autonav.rl import PPOConfig, train_ppo
from autonav.rl.ppo import kl_to_start, make_optimizer
from test_rl import _corridor_venv, make_agent


def test_the_critic_only_phase_leaves_every_actor_and_encoder_weight_bitwise(tmp_path: Path) -> None:
    agent = make_agent(seed=5)
    policy_before = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    encoder_before = {k: v.clone() for k, v in agent.encoder.state_dict().items()}
    # three critic-only rollouts, then one policy update at the schedules' start (actor and critic rate 0)
    config = PPOConfig(num_steps=6, num_epochs=2, num_minibatches=2, critic_warmup_updates=3, actor_warmup_updates=1,
                       critic_lr_start=0.0, critic_lr_end=0.0)
    train_ppo(agent, _corridor_venv(2), config, total_steps=12, out_dir=tmp_path, progress=False)
    after = agent.policy.state_dict()
    moved = [k for k in policy_before if not torch.equal(policy_before[k], after[k])]
    assert moved and all(k.startswith("critic.") for k in moved), moved
    assert all(torch.equal(v, agent.encoder.state_dict()[k]) for k, v in encoder_before.items())


def test_the_actor_schedule_starts_at_zero_and_the_critic_schedule_follows_its_config() -> None:
    config = PPOConfig(lr=1e-4, actor_warmup_updates=4, critic_lr_start=1e-3, critic_lr_end=2e-4)
    rates = [config.learning_rates(u, 10) for u in range(6)]
    assert rates[0] == (0.0, pytest.approx(1e-3))
    assert rates[2] == (pytest.approx(0.5e-4), pytest.approx(6e-4))
    assert rates[4] == rates[5] == (pytest.approx(1e-4), pytest.approx(2e-4))
    annealed = PPOConfig(lr=1e-4, actor_warmup_updates=4, anneal_lr=True)
    assert annealed.learning_rates(2, 10) == (pytest.approx(0.5e-4 * 0.8), pytest.approx(1e-4 * 0.8))
    # one parameter group without the schedules (bitwise the earlier optimiser), two with them
    agent = make_agent()
    assert len(make_optimizer(agent.policy, PPOConfig()).param_groups) == 1
    groups = make_optimizer(agent.policy, config).param_groups
    critic = {id(p) for p in agent.policy.critic.parameters()}
    assert len(groups) == 2 and {id(p) for p in groups[1]["params"]} == critic


def test_a_training_run_steps_with_the_scheduled_rates(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import autonav.rl.trainer as trainer

    seen: list[tuple[float, float]] = []
    original = trainer.ppo_update

    def spy(policy: Any, optimizer: torch.optim.Optimizer, *args: Any) -> dict[str, float]:
        seen.append((optimizer.param_groups[0]["lr"], optimizer.param_groups[1]["lr"]))
        return original(policy, optimizer, *args)

    monkeypatch.setattr(trainer, "ppo_update", spy)
    config = PPOConfig(num_steps=4, num_epochs=1, num_minibatches=2, lr=1e-3, actor_warmup_updates=2,
                       critic_lr_start=4e-3)
    train_ppo(make_agent(), _corridor_venv(2), config, total_steps=8 * 4, out_dir=tmp_path, progress=False)
    assert seen == [(0.0, 4e-3), (0.5e-3, 2.5e-3), (1e-3, 1e-3), (1e-3, 1e-3)]


def test_kl_to_start_equals_a_hand_computed_divergence() -> None:
    p = torch.tensor([[0.5, 0.25, 0.25], [0.1, 0.8, 0.1]])
    q = torch.tensor([[0.25, 0.5, 0.25], [0.1, 0.1, 0.8]])
    by_hand = (0.5 * math.log(2) + 0.25 * math.log(0.5)) + (0.8 * math.log(8) + 0.1 * math.log(1 / 8))
    assert float(kl_to_start(p.log(), q.log())) == pytest.approx(by_hand / 2)
    assert float(kl_to_start(p.log(), p.log())) == 0.0


def test_the_kl_leash_holds_the_policy_nearer_its_start(tmp_path: Path) -> None:
    def drift(coef: float) -> float:
        agent = make_agent(seed=1)
        start = {k: v.clone() for k, v in agent.policy.state_dict().items()}
        config = PPOConfig(num_steps=8, num_epochs=4, num_minibatches=2, lr=3e-3, kl_to_start_coef=coef)
        train_ppo(agent, _corridor_venv(2), config, total_steps=16 * 6, out_dir=tmp_path / str(coef), progress=False)
        return sum(float((agent.policy.state_dict()[k] - v).pow(2).sum()) for k, v in start.items()
                   if k.startswith("actor."))

    assert drift(5.0) < drift(0.0)


def test_resume_in_the_middle_of_the_warm_up_with_the_leash_is_bitwise(tmp_path: Path) -> None:
    config = PPOConfig(num_steps=5, num_epochs=2, num_minibatches=2, checkpoint_interval=2, critic_warmup_updates=1,
                       actor_warmup_updates=4, critic_lr_start=2e-3, kl_to_start_coef=0.5)
    straight = make_agent(seed=3)
    train_ppo(straight, _corridor_venv(2), config, total_steps=10 * 6, out_dir=tmp_path / "a", progress=False)
    interrupted = make_agent(seed=3)

    def killed_after_three(update: int, global_step: int) -> None:
        if update == 3:  # mid warm-up; the checkpoint of update 2 is on disk
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_ppo(interrupted, _corridor_venv(2), config, total_steps=10 * 6, out_dir=tmp_path / "b", progress=False,
                  callback=killed_after_three, callback_every=1)
    resumed = make_agent(seed=7)  # other weights: the policy and the leash's start policy come from the checkpoint
    resumed.encoder.load_state_dict(straight.encoder.state_dict())
    train_ppo(resumed, _corridor_venv(2), config, total_steps=10 * 6, out_dir=tmp_path / "b", resume=True,
              progress=False)
    a, b = straight.policy.state_dict(), resumed.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_bad_recipes_are_one_line_config_errors() -> None:
    with pytest.raises(ConfigValueError, match="actor_warmup_updates: 9 is longer than the run's 2 PPO updates"):
        RetrainPPOConfig(total_steps=256, num_envs=2, num_steps=64, actor_warmup_updates=9)
    with pytest.raises(ConfigValueError, match="critic_lr_end"):
        PPOConfig(critic_lr_end=1e-4)
    with pytest.raises(ConfigValueError, match="critic_lr_start"):
        PPOConfig(critic_lr_start=1e-4)
    with pytest.raises(ConfigValueError, match="critic_lr_start"):
        PPOConfig(critic_lr_start=-1e-4, actor_warmup_updates=2)


def test_a_non_finite_ppo_loss_stops_the_run_before_it_is_saved(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    import autonav.rl.trainer as trainer
    from autonav.errors import TrainingError

    original = trainer.ppo_update

    def poisoned(*args: Any) -> dict[str, float]:
        return {**original(*args), "value_loss": float("nan")}

    monkeypatch.setattr(trainer, "ppo_update", poisoned)
    config = PPOConfig(num_steps=4, num_epochs=1, num_minibatches=2, checkpoint_interval=1)
    with pytest.raises(TrainingError, match="value_loss is nan"):
        train_ppo(make_agent(), _corridor_venv(2), config, total_steps=8 * 3, out_dir=tmp_path, progress=False)
    assert not (tmp_path / "checkpoints" / "ppo_last.pt").exists()
