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

**Data parallel (DD-PPO, Wijmans et al. 2020).** Under torchrun every rank holds its own envs' rollout and
the same weights and numpy ``rng``; each splits its envs into ``num_minibatches`` groups with that rng, and
global minibatch ``j`` is the union of the ranks' ``j``-th groups. Per minibatch: the advantages are
normalised with the global mean / std (one all-reduce of count, sum and sum of squares), each rank's loss
is weighted by ``W * n_rank / n_global`` (its share of the global minibatch's samples: shares differ where
preemption cut a rollout short), so the rank-averaged gradient (:func:`all_reduce_gradients`) is that of
the global minibatch's per-sample mean loss; the norm clip then sees the global gradient, every rank takes
the same optimiser step, and the logged means (losses, ``approx_kl``, ``clip_fraction``, explained
variance) are global, so ``target_kl`` stops the same epoch on every rank. The result equals one process
holding all the envs, up to float rounding. In a world of one none of this runs: the update is bitwise
what it was.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from autonav.policy import RecurrentPolicy
from autonav.rl.config import PPOConfig
from autonav.rl.rollout import Rollout
from autonav.utils.distributed import all_reduce_gradients, all_reduce_sum, context


def make_optimizer(policy: RecurrentPolicy, config: PPOConfig) -> torch.optim.Adam:
    """Adam over the policy's parameters only (the encoder is frozen and never handed to the optimiser).

    With PIRLNav's schedules (``config.split_lr``) it has two parameter groups, the actor (everything but
    the critic head) first and the critic second, whose learning rates :func:`set_learning_rates` sets."""
    kwargs = {"lr": config.lr, "eps": config.adam_eps, "betas": tuple(config.adam_betas),
              "weight_decay": config.weight_decay}
    if not config.split_lr:
        return torch.optim.Adam(policy.parameters(), **kwargs)
    critic = {id(p) for p in critic_parameters(policy)}
    actor = [p for p in policy.parameters() if id(p) not in critic]
    return torch.optim.Adam([{"params": actor}, {"params": critic_parameters(policy)}], **kwargs)


def set_learning_rates(optimizer: torch.optim.Optimizer, config: PPOConfig, update: int, num_updates: int) -> None:
    """The learning rates of policy update ``update``: the split schedules (:meth:`PPOConfig.learning_rates`),
    or the one rate, annealed when ``anneal_lr``."""
    if config.split_lr:
        actor, critic = config.learning_rates(update, num_updates)
        optimizer.param_groups[0]["lr"], optimizer.param_groups[1]["lr"] = actor, critic
    elif config.anneal_lr:
        for group in optimizer.param_groups:
            group["lr"] = config.lr * (1.0 - update / num_updates)


def kl_to_start(start_log_probs: Tensor, log_probs: Tensor) -> Tensor:
    """Mean over steps of ``KL(pi_start || pi) = sum_a p_start(a) (log p_start(a) - log p(a))`` from the
    two full log-probability tensors ``[..., A]`` (``PPOConfig.kl_to_start_coef``)."""
    return (start_log_probs.exp() * (start_log_probs - log_probs)).sum(-1).mean()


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


def global_explained_variance(predicted: Tensor, target: Tensor) -> float:
    """:func:`explained_variance` over every rank's samples (the function itself in a world of one)."""
    if not context().distributed:
        return explained_variance(predicted, target)
    t, e = target.detach().double(), (target - predicted).detach().double()
    n = torch.tensor(float(t.numel()), dtype=torch.float64, device=t.device)
    n, st, stt, se, see = all_reduce_sum(torch.stack([n, t.sum(), (t * t).sum(), e.sum(), (e * e).sum()])).tolist()
    var = stt / n - (st / n) ** 2
    if var <= 0:
        return float("nan")
    return float(1.0 - (see / n - (se / n) ** 2) / var)


class _Share:
    """This rank's part of a global minibatch (DD-PPO): its sample count against the global one."""

    def __init__(self, count: int, total: float) -> None:
        self.count, self.total = count, total

    @property
    def weight(self) -> float:
        """Loss weight making the rank-mean gradient the global per-sample mean's: ``W * n / N``."""
        return context().world_size * self.count / self.total

    def mean(self, stats: dict[str, float], device: torch.device) -> dict[str, float]:
        """Global per-sample means of this rank's per-sample means ``stats`` (one all-reduce)."""
        local = torch.tensor([stats[k] * self.count for k in stats], dtype=torch.float64, device=device)
        return dict(zip(stats, (all_reduce_sum(local) / self.total).tolist()))


def _global_moments(x: Tensor) -> tuple[_Share, Tensor, Tensor]:
    """The share of ``x`` in the global minibatch, and the global mean and (unbiased) std of ``x``."""
    x64 = x.detach().double()
    n = torch.tensor(float(x.numel()), dtype=torch.float64, device=x.device)
    total, s, ss = all_reduce_sum(torch.stack([n, x64.sum(), (x64 * x64).sum()])).unbind()
    mean = s / total
    var = ((ss - s * mean) / (total - 1).clamp_min(1)).clamp_min(0)
    return _Share(x.numel(), float(total)), mean.to(x.dtype), var.sqrt().to(x.dtype)


def _global_count(count: int, device: torch.device) -> _Share:
    """The share of ``count`` samples in the global minibatch (one all-reduce)."""
    total = all_reduce_sum(torch.tensor([float(count)], dtype=torch.float64, device=device))
    return _Share(count, float(total))


def ppo_update(
    policy: RecurrentPolicy,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    advantages: Tensor,
    returns: Tensor,
    config: PPOConfig,
    rng: np.random.Generator,
    start_log_probs: Tensor | None = None,
) -> dict[str, float]:
    """``num_epochs`` passes of env-minibatch PPO over one rollout; returns means of the losses and diagnostics.

    ``start_log_probs [T, N, A]``: the start policy's action log-probabilities over the rollout, for the
    ``kl_to_start_coef`` leash (:func:`kl_to_start`); needed when that weight is above 0.

    ``approx_kl`` is the low-variance estimator ``E[(r - 1) - log r]``; ``clip_fraction`` the share of steps
    whose ratio left ``[1 - clip, 1 + clip]``; ``explained_variance`` compares the rollout's values to the
    returns (how well the critic predicted what followed, before this update).
    """
    totals: dict[str, list[float]] = {
        k: [] for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "grad_norm",
                        "kl_to_start")
    }
    if config.kl_to_start_coef > 0 and start_log_probs is None:
        raise ValueError("ppo_update: kl_to_start_coef > 0 needs the start policy's log-probabilities")
    epochs_run = 0
    for _ in range(config.num_epochs):
        epoch_kl = []
        for env_index in env_minibatches(rollout.num_envs, config.num_minibatches, rng):
            stats = _minibatch_step(policy, optimizer, rollout, advantages, returns, config, env_index, start_log_probs)
            for key, value in stats.items():
                totals[key].append(value)
            epoch_kl.append(stats["approx_kl"])
        epochs_run += 1
        if config.target_kl is not None and float(np.mean(epoch_kl)) > config.target_kl:
            break
    result = {key: float(np.mean(values)) for key, values in totals.items()}
    result["explained_variance"] = global_explained_variance(rollout.values.flatten(), returns.flatten())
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
    start_log_probs: Tensor | None = None,
) -> dict[str, float]:
    """One gradient step on the envs ``env_index`` (their whole ``[T, n]`` sequences); under torchrun on this
    rank's part of the global minibatch (module docstring)."""
    mb = rollout.select_envs(env_index)
    idx = torch.as_tensor(env_index, dtype=torch.long, device=advantages.device)
    mb_adv, mb_ret = advantages[:, idx], returns[:, idx]
    new = policy.evaluate_actions(mb.features, mb.goals, mb.prev_actions, mb.hidden0, mb.masks, mb.actions)

    log_ratio = new.log_prob - mb.log_probs
    ratio = log_ratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clip_fraction = ((ratio - 1.0).abs() > config.clip_coef).float().mean()

    share: _Share | None = None
    if context().distributed:
        share, adv_mean, adv_std = _global_moments(mb_adv)
        if config.norm_adv and share.total > 1:
            mb_adv = (mb_adv - adv_mean) / (adv_std + 1e-8)
    elif config.norm_adv and mb_adv.numel() > 1:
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
    leash = torch.zeros(())
    if config.kl_to_start_coef > 0 and start_log_probs is not None:
        leash = kl_to_start(start_log_probs[:, idx], new.log_probs)
        loss = loss + config.kl_to_start_coef * leash
    optimizer.zero_grad(set_to_none=True)
    (loss if share is None else loss * share.weight).backward()
    all_reduce_gradients(policy.parameters())  # before the clip: it must see the global gradient
    grad_norm = nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
    optimizer.step()
    stats = {
        "policy_loss": float(policy_loss.detach()),
        "value_loss": float(value_loss.detach()),
        "entropy": float(entropy.detach()),
        "approx_kl": float(approx_kl),
        "clip_fraction": float(clip_fraction),
        "kl_to_start": float(leash.detach()),
    }
    if share is not None:
        stats = share.mean(stats, advantages.device)
    return {**stats, "grad_norm": float(grad_norm)}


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
    gradient, so every action probability stays bitwise what it was. Under torchrun the minibatches are
    global and the gradients averaged as in :func:`ppo_update`.
    """
    core = _core_outputs(policy, rollout)  # [T, N, H], fixed while only the head learns
    params = [p for group in optimizer.param_groups for p in group["params"]]
    distributed = context().distributed
    losses = []
    for _ in range(config.critic_warmup_epochs):
        for env_index in env_minibatches(rollout.num_envs, config.num_minibatches, rng):
            idx = torch.as_tensor(env_index, dtype=torch.long, device=returns.device)
            value = policy.critic(core[:, idx]).squeeze(-1)
            loss = 0.5 * ((value - returns[:, idx]) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            if distributed:
                share = _global_count(value.numel(), returns.device)
                (loss * share.weight).backward()
                all_reduce_gradients(params)
                losses.append(share.mean({"value_loss": float(loss.detach())}, returns.device)["value_loss"])
            else:
                loss.backward()
                losses.append(float(loss.detach()))
            optimizer.step()
    return {"value_loss": float(np.mean(losses)),
            "explained_variance": global_explained_variance(rollout.values.flatten(), returns.flatten())}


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


__all__ = ["critic_parameters", "env_minibatches", "explained_variance", "global_explained_variance", "make_optimizer",
           "ppo_update", "value_only_update"]
