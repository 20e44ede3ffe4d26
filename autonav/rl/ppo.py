"""The PPO update for the recurrent policy: clipped surrogate, (clipped) value loss, entropy bonus.

Only the loss lives here (STYLE item 4): rollouts come from :mod:`autonav.rl.rollout`, advantages from
:mod:`autonav.rl.gae`, the loop and checkpoints from :mod:`autonav.rl.trainer`.

**Minibatches are sets of environments, not of timesteps** (STYLE item 2). A GRU's output at step ``t``
depends on every earlier step of the episode, so a minibatch keeps whole env sequences ``[T, n]`` in
order and replays them with :meth:`RecurrentPolicy.evaluate_actions` from the rollout's stored start state
``hidden0`` and its masks. With unchanged weights this reproduces the rollout's log-probs and values, so
the first ratio is exactly 1; after an optimiser step the replayed hidden states are recomputed with the
new weights (no stale states from collection time).

The inputs are the stored frozen-encoder features, so no CNN runs in the update and the optimiser holds
only the policy's parameters.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from autonav.policy import RecurrentPolicy
from autonav.rl.config import PPOConfig
from autonav.rl.rollout import Rollout


def make_optimizer(policy: RecurrentPolicy, config: PPOConfig) -> torch.optim.Adam:
    """Adam over the policy's parameters only (the encoder is frozen and never handed to the optimiser)."""
    return torch.optim.Adam(policy.parameters(), lr=config.lr, eps=config.adam_eps, betas=tuple(config.adam_betas),
                            weight_decay=config.weight_decay)


def critic_parameters(policy: nn.Module) -> list[nn.Parameter]:
    """The value head alone: training it cannot change a single action probability."""
    return list(policy.critic.parameters())


def env_minibatches(num_envs: int, num_minibatches: int, rng: np.random.Generator) -> list[np.ndarray]:
    """A random partition of env indices into ``num_minibatches`` near-equal groups (each env exactly once)."""
    if not 1 <= num_minibatches <= num_envs:
        raise ValueError(
            f"num_minibatches: expected 1..{num_envs} (minibatches hold whole envs; there are {num_envs}), "
            f"got {num_minibatches}"
        )
    return [np.sort(part) for part in np.array_split(rng.permutation(num_envs), num_minibatches)]


def explained_variance(predicted: Tensor, target: Tensor) -> float:
    """``1 - Var(target - predicted) / Var(target)``: 1 is a perfect critic, <= 0 no better than a constant."""
    var = target.var(unbiased=False)
    if var == 0:
        return float("nan")
    return float(1.0 - (target - predicted).var(unbiased=False) / var)


def ppo_update(
    policy: RecurrentPolicy,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    advantages: Tensor,
    returns: Tensor,
    config: PPOConfig,
    rng: np.random.Generator,
) -> dict[str, float]:
    """``num_epochs`` passes of env-minibatch PPO over one rollout; returns means of the losses and diagnostics.

    ``approx_kl`` is the low-variance estimator ``E[(r - 1) - log r]``; ``clip_fraction`` the share of steps
    whose ratio left ``[1 - clip, 1 + clip]``; ``explained_variance`` compares the rollout's values to the
    returns (how well the critic predicted what followed, before this update).
    """
    totals: dict[str, list[float]] = {
        k: [] for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "grad_norm")
    }
    epochs_run = 0
    for _ in range(config.num_epochs):
        epoch_kl = []
        for env_index in env_minibatches(rollout.num_envs, config.num_minibatches, rng):
            stats = _minibatch_step(policy, optimizer, rollout, advantages, returns, config, env_index)
            for key, value in stats.items():
                totals[key].append(value)
            epoch_kl.append(stats["approx_kl"])
        epochs_run += 1
        if config.target_kl is not None and float(np.mean(epoch_kl)) > config.target_kl:
            break
    result = {key: float(np.mean(values)) for key, values in totals.items()}
    result["explained_variance"] = explained_variance(rollout.values.flatten(), returns.flatten())
    result["epochs"] = float(epochs_run)
    result["lr"] = float(optimizer.param_groups[0]["lr"])
    return result


def _minibatch_step(
    policy: RecurrentPolicy,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    advantages: Tensor,
    returns: Tensor,
    config: PPOConfig,
    env_index: np.ndarray,
) -> dict[str, float]:
    """One gradient step on the envs ``env_index`` (their whole ``[T, n]`` sequences)."""
    mb = rollout.select_envs(env_index)
    idx = torch.as_tensor(env_index, dtype=torch.long, device=advantages.device)
    mb_adv, mb_ret = advantages[:, idx], returns[:, idx]
    new = policy.evaluate_actions(mb.features, mb.goals, mb.prev_actions, mb.hidden0, mb.masks, mb.actions)

    log_ratio = new.log_prob - mb.log_probs
    ratio = log_ratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clip_fraction = ((ratio - 1.0).abs() > config.clip_coef).float().mean()

    if config.norm_adv and mb_adv.numel() > 1:
        mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
    clipped_ratio = ratio.clamp(1.0 - config.clip_coef, 1.0 + config.clip_coef)
    policy_loss = torch.max(-mb_adv * ratio, -mb_adv * clipped_ratio).mean()

    if config.clip_value_loss:
        value_clipped = mb.values + (new.value - mb.values).clamp(-config.clip_coef, config.clip_coef)
        value_loss = 0.5 * torch.max((new.value - mb_ret) ** 2, (value_clipped - mb_ret) ** 2).mean()
    else:
        value_loss = 0.5 * ((new.value - mb_ret) ** 2).mean()
    entropy = new.entropy.mean()

    loss = policy_loss - config.entropy_coef * entropy + config.value_coef * value_loss
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
    optimizer.step()
    return {
        "policy_loss": float(policy_loss.detach()),
        "value_loss": float(value_loss.detach()),
        "entropy": float(entropy.detach()),
        "approx_kl": float(approx_kl),
        "clip_fraction": float(clip_fraction),
        "grad_norm": float(grad_norm),
    }


def value_only_update(
    policy: RecurrentPolicy,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    returns: Tensor,
    config: PPOConfig,
    rng: np.random.Generator,
) -> dict[str, float]:
    """Critic warm-up: ``critic_warmup_epochs`` passes of unclipped value regression on one rollout.

    Only the value head is in ``optimizer`` and the GRU outputs it reads are replayed once without
    gradient, so every action probability stays bitwise what it was.
    """
    core = _core_outputs(policy, rollout)  # [T, N, H], fixed while only the head learns
    losses = []
    for _ in range(config.critic_warmup_epochs):
        for env_index in env_minibatches(rollout.num_envs, config.num_minibatches, rng):
            idx = torch.as_tensor(env_index, dtype=torch.long, device=returns.device)
            value = policy.critic(core[:, idx]).squeeze(-1)
            loss = 0.5 * ((value - returns[:, idx]) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
    return {"value_loss": float(np.mean(losses)),
            "explained_variance": explained_variance(rollout.values.flatten(), returns.flatten())}


def _core_outputs(policy: RecurrentPolicy, rollout: Rollout) -> Tensor:
    """The GRU outputs ``[T, N, H]`` the heads read, replayed from the rollout's start state."""
    captured: list[Tensor] = []
    handle = policy.critic.register_forward_hook(lambda _m, inputs, _o: captured.append(inputs[0]))
    try:
        with torch.no_grad():
            policy.forward_sequence(rollout.features, rollout.goals, rollout.prev_actions, rollout.hidden0,
                                    rollout.masks)
    finally:
        handle.remove()
    return captured[0].detach()


__all__ = ["critic_parameters", "env_minibatches", "explained_variance", "make_optimizer", "ppo_update",
           "value_only_update"]
