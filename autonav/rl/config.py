"""Settings of recurrent PPO (Stage 3). Defaults are the paper's where it gives them (Sec. 4.1: gamma 0.99,
GAE 0.95, weight decay 1e-3, 128-step rollouts, 4 epochs, "batch size 1" read as one minibatch per epoch)
and PPO's usual values (Schulman et al. 2017; habitat-baselines) elsewhere.

The number of environments is not a setting here: it is whatever the vector env passed to
:func:`autonav.rl.train_ppo` holds (the paper uses 16).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PPOConfig:
    """One field per knob of the PPO update and its rollouts; loads from YAML via ``autonav.config.from_dict``."""

    num_steps: int = 128
    """Rollout length: steps collected per environment before each update."""
    num_epochs: int = 4
    """Passes over each rollout in the update."""
    num_minibatches: int = 1
    """Minibatches per epoch; each holds whole environment sequences (``num_envs`` must be >= this)."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE's tau / lambda: bias-variance trade-off of the advantage estimate."""
    clip_coef: float = 0.2
    """Clipping range of the probability ratio in the surrogate objective."""
    clip_value_loss: bool = True
    """Also clip the value update to ``clip_coef`` around the rollout's value (PPO2 / habitat-baselines)."""
    value_coef: float = 0.5
    """Weight of the value loss."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus."""
    norm_adv: bool = True
    """Normalise advantages to zero mean and unit std within each minibatch."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip of the policy's parameters."""
    lr: float = 2.5e-4
    """Adam learning rate."""
    adam_eps: float = 1e-5
    """Adam epsilon."""
    adam_betas: tuple[float, float] = (0.5, 0.999)
    """Adam betas: seed §4.1 fine-tunes with "the same configuration as BC", i.e. (0.5, 0.999)."""
    critic_warmup_updates: int = 0
    """Rollouts before the first policy update that train the critic alone (value head only, so the policy
    is untouched): a BC start has a critic that knows nothing, and its advantages would be noise."""
    critic_warmup_epochs: int = 10
    """Passes over each warm-up rollout."""
    critic_warmup_lr: float = 1e-3
    """Adam learning rate of the critic warm-up."""
    weight_decay: float = 1e-3
    """Adam weight decay (L2) on the policy's parameters."""
    anneal_lr: bool = False
    """Decay the learning rate linearly to 0 over the run."""
    target_kl: float | None = None
    """Stop an update's remaining epochs once the mean approx-KL of an epoch exceeds this (None: never)."""
    checkpoint_interval: int = 10
    """Write the resumable checkpoint every this many updates (and after the last one)."""
    seed: int = 0
    """Seeds action sampling, minibatch shuffling and the vector env's resets."""

    def __post_init__(self) -> None:
        positive_ints = ("num_steps", "num_epochs", "num_minibatches", "checkpoint_interval", "critic_warmup_epochs")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected an int >= 1, got {value!r}")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}: expected a value in [0, 1], got {value!r}")
        if not isinstance(self.critic_warmup_updates, int) or self.critic_warmup_updates < 0:
            raise ValueError(f"critic_warmup_updates: expected an int >= 0, got {self.critic_warmup_updates!r}")
        if not all(0.0 <= b < 1.0 for b in self.adam_betas) or len(self.adam_betas) != 2:
            raise ValueError(f"adam_betas: expected two values in [0, 1), got {list(self.adam_betas)}")
        for name in ("clip_coef", "lr", "adam_eps", "max_grad_norm", "critic_warmup_lr"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected > 0, got {getattr(self, name)!r}")
        for name in ("value_coef", "entropy_coef", "weight_decay"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)!r}")
        if self.target_kl is not None and self.target_kl <= 0:
            raise ValueError(f"target_kl: expected > 0 or null, got {self.target_kl!r}")
