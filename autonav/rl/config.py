"""Settings of recurrent PPO (Stage 3). Defaults are the paper's where it gives them (Sec. 4.1: gamma 0.99,
GAE 0.95, weight decay 1e-3, 128-step rollouts, 4 epochs, "batch size 1" read as one minibatch per epoch)
and PPO's usual values (Schulman et al. 2017; habitat-baselines) elsewhere.

The number of environments is not a setting here: it is whatever the vector env passed to
:func:`autonav.rl.train_ppo` holds (the paper uses 16); under ``torchrun`` each rank passes its own share
(DD-PPO, :mod:`autonav.rl.trainer`).
"""

from __future__ import annotations

from dataclasses import dataclass

from autonav.config import ConfigValueError, bounded, check_bounds, seed_field


@dataclass
class PPOConfig:
    """One field per knob of the PPO update and its rollouts; loads from YAML via ``autonav.config.from_dict``."""

    num_steps: int = bounded(128, ge=1, integer=True)
    """Rollout length: steps collected per environment before each update."""
    num_epochs: int = bounded(4, ge=1, integer=True)
    """Passes over each rollout in the update."""
    num_minibatches: int = bounded(1, ge=1, integer=True)
    """Minibatches per epoch; each holds whole environment sequences (``num_envs`` must be >= this; under
    torchrun the envs of each rank, since every rank splits its own envs into this many groups)."""
    gamma: float = bounded(0.99, ge=0.0, le=1.0)
    """Discount factor."""
    gae_lambda: float = bounded(0.95, ge=0.0, le=1.0)
    """GAE's tau / lambda: bias-variance trade-off of the advantage estimate."""
    clip_coef: float = bounded(0.2, gt=0.0)
    """Clipping range of the probability ratio in the surrogate objective."""
    clip_value_loss: bool = True
    """Also clip the value update to ``clip_coef`` around the rollout's value (PPO2 / habitat-baselines)."""
    value_coef: float = bounded(0.5, ge=0.0)
    """Weight of the value loss."""
    entropy_coef: float = bounded(0.01, ge=0.0)
    """Weight of the entropy bonus."""
    norm_adv: bool = True
    """Normalise advantages to zero mean and unit std within each minibatch."""
    max_grad_norm: float = bounded(0.5, gt=0.0)
    """Global gradient-norm clip of the policy's parameters."""
    lr: float = bounded(2.5e-4, gt=0.0)
    """Adam learning rate."""
    adam_eps: float = bounded(1e-5, gt=0.0)
    """Adam epsilon."""
    adam_betas: tuple[float, float] = (0.5, 0.999)
    """Adam betas: seed §4.1 fine-tunes with "the same configuration as BC", i.e. (0.5, 0.999)."""
    critic_warmup_updates: int = bounded(0, ge=0, integer=True)
    """Rollouts before the first policy update that train the critic alone (value head only, so the policy
    is untouched): a BC start has a critic that knows nothing, and its advantages would be noise."""
    critic_warmup_epochs: int = bounded(10, ge=1, integer=True)
    """Passes over each warm-up rollout."""
    critic_warmup_lr: float = bounded(1e-3, gt=0.0)
    """Adam learning rate of the critic warm-up."""
    weight_decay: float = bounded(1e-3, ge=0.0)
    """Adam weight decay (L2) on the policy's parameters."""
    anneal_lr: bool = False
    """Decay the learning rate linearly to 0 over the run."""
    actor_warmup_updates: int = bounded(0, ge=0, integer=True)
    """PIRLNav's actor warm-up (Ramrakhya et al. 2023): the learning rate of everything but the critic head
    rises linearly from 0 at the first policy update to ``lr`` after this many updates, so the first updates,
    made on a critic that is still settling, cannot undo the imitated policy. 0: ``lr`` from the start."""
    critic_lr_start: float | None = bounded(None, ge=0.0)
    """PIRLNav's second schedule: the critic head's learning rate starts here at the first policy update and
    moves linearly to ``critic_lr_end`` over ``actor_warmup_updates`` (then stays there). None: the critic
    follows ``lr`` like the rest of the policy (one parameter group, as before)."""
    critic_lr_end: float | None = bounded(None, ge=0.0)
    """Where the critic's schedule ends (None: ``lr``)."""
    kl_to_start_coef: float = bounded(0.0, ge=0.0)
    """Weight of ``KL(pi_start || pi)``, the divergence of the policy from the one PPO started from, averaged
    over the minibatch's steps and added to the loss: a leash that keeps early updates from unlearning the
    imitation policy (0: off). The start policy is replayed over each rollout with its own GRU state."""
    target_kl: float | None = bounded(None, gt=0.0)
    """Stop an update's remaining epochs once the mean approx-KL of an epoch exceeds this (None: never)."""
    checkpoint_interval: int = bounded(10, ge=1, integer=True)
    """Write the resumable checkpoint every this many updates (and after the last one)."""
    preempt_threshold: float | None = bounded(None, gt=0.0, le=1.0)
    """DD-PPO's preemption threshold (Wijmans et al. 2020, Sec. 4): once this fraction of the ranks has
    collected its whole rollout, the stragglers stop theirs early (the paper uses 0.6). None: never; ignored
    in a world of one. A preempted rollout is shorter, so runs with it are not reproducible bitwise."""
    preempt_min_fraction: float = bounded(0.25, ge=0.0, le=1.0)
    """No rank is preempted before it has collected this fraction of ``num_steps`` (DD-PPO: 0.25)."""
    seed: int = seed_field()
    """Seeds action sampling, minibatch shuffling and the vector env's resets (offset per rank under torchrun,
    rank 0 unchanged)."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.critic_lr_end is not None and self.critic_lr_start is None:
            raise ConfigValueError("critic_lr_end", "needs critic_lr_start (the schedule's other end)")
        if self.critic_lr_start is not None and self.actor_warmup_updates == 0:
            raise ConfigValueError("critic_lr_start", "the critic's schedule runs over actor_warmup_updates; set it > 0")

    @property
    def split_lr(self) -> bool:
        """The actor and the critic head take their own learning rates (two optimiser parameter groups)."""
        return self.actor_warmup_updates > 0 or self.critic_lr_start is not None

    def learning_rates(self, update: int, num_updates: int) -> tuple[float, float]:
        """(actor, critic) learning rates of policy update ``update`` (0-based) of ``num_updates``.

        The actor's warms up linearly from 0 (update 0 steps with lr 0, so it moves only the critic), the
        critic's runs from ``critic_lr_start`` to ``critic_lr_end``; ``anneal_lr`` then scales both down to 0
        over the run."""
        warm = self.actor_warmup_updates
        fraction = 1.0 if warm == 0 else min(1.0, update / warm)
        actor = self.lr * fraction
        if self.critic_lr_start is None:
            critic = self.lr
        else:
            end = self.lr if self.critic_lr_end is None else self.critic_lr_end
            critic = self.critic_lr_start + (end - self.critic_lr_start) * fraction
        if self.anneal_lr:
            scale = 1.0 - update / num_updates
            actor, critic = actor * scale, critic * scale
        return actor, critic
        if not all(0.0 <= b < 1.0 for b in self.adam_betas) or len(self.adam_betas) != 2:
            raise ConfigValueError("adam_betas", f"expected two values in [0, 1), got {list(self.adam_betas)}")
