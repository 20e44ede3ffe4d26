"""Stage 3: fine-tune the recurrent policy with PPO, encoder frozen - the loop, logging and checkpoints.

Read top to bottom, one update is: collect a rollout (:class:`RolloutCollector`), GAE
(:func:`compute_gae`), the PPO epochs (:func:`ppo_update`), log, and every ``checkpoint_interval`` updates
write ``<out_dir>/checkpoints/ppo_last.pt`` atomically.

**Critic warm-up.** With ``critic_warmup_updates > 0`` the first rollouts train the value head alone
(:func:`value_only_update`) before any policy update: a BC start comes with a critic that knows nothing,
whose advantages would only be noise that wears the imitated policy down.

**Callback.** ``callback(update, global_step)`` runs after every ``callback_every`` updates and after the
last one, inside the loop (periodic validation). It must not touch the trainer's RNGs or envs; then the
weights are the same whatever ``callback_every`` is.

**Resume** restores the policy, the optimiser (Adam moments, step counts), the update and step counters,
the RNG states and the recent-episode window, then continues with the next update. Environments cannot be
checkpointed, so after writing each checkpoint an uninterrupted run restarts its episodes exactly as a
resumed one does (envs reset with ``seed + update + warm-ups``; the cut episodes bootstrap from the value
of the state they were cut in, like a time limit). A run resumed from a checkpoint therefore ends with
bitwise the weights of an uninterrupted one. A checkpoint records a digest of the frozen encoder's weights, and resuming with
a different encoder is refused: the policy was trained on that encoder's features.

**Data parallel (DD-PPO, Wijmans et al. 2020).** Under ``torchrun --nproc-per-node W`` every rank calls
:func:`train_ppo` with its own vector env, an equal share of the envs; the ranks then compute what one
process holding all the envs would, up to float rounding (:mod:`autonav.rl.ppo` for the update):

* every rank starts from rank 0's policy (broadcast once, after a resume too) and checks that its frozen
  encoder is rank 0's;
* rank ``r``'s envs are seeded as the global envs ``r * n ...`` of one process with all of them (``seed +
  r * n + i``), and its action sampling generator starts at ``seed + r * RANK_SEED_STRIDE``; rank 0 and a
  world of one are unchanged. The numpy ``rng`` that draws the minibatch partitions is the same on every
  rank, so the minibatches are the same global ones everywhere;
* ``global_step`` and ``episodes`` count every rank's steps and episodes, and the episode window holds
  every rank's episodes (all-gathered each update, in rank order), so it is the same on every rank;
* rank 0 alone writes the checkpoint (with every rank's sampling-generator state, so each rank resumes
  its own stream), logs to ``writer`` and shows the progress bar; a barrier after each checkpoint lets no
  rank read it early. Every rank resumes from that one file. ``callback`` runs on every rank;
* **preemption** (DD-PPO Sec. 4, ``PPOConfig.preempt_threshold``): once that fraction of the ranks has
  finished its rollout, the others stop theirs early (:class:`autonav.rl.rollout.RolloutPreemption`) and
  bootstrap from where they stopped; the update weights each rank by its sample count and
  ``global_step`` counts the steps actually taken. Ignored in a world of one.

A world of one runs exactly as before, bitwise.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from autonav.config import to_dict
from autonav.errors import CheckpointError, TrainingError
from autonav.policy import Agent
from autonav.rl.config import PPOConfig
from autonav.rl.gae import compute_gae
from autonav.rl.ppo import critic_parameters, make_optimizer, ppo_update, set_learning_rates, value_only_update
from autonav.rl.rollout import EpisodeRecord, Rollout, RolloutCollector, RolloutPreemption
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.distributed import DistContext, all_reduce_sum, barrier, broadcast_module, broadcast_object, context

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter

CHECKPOINT_NAME = "checkpoints/ppo_last.pt"
"""Where :func:`train_ppo` keeps its resumable checkpoint, relative to ``out_dir``."""

EPISODE_WINDOW = 100
"""Finished episodes averaged for the reported return / Success / SPL (as SB3's ``ep_info_buffer``)."""

RANK_SEED_STRIDE = 1_000_003
"""A prime: rank ``r`` seeds its action sampling with ``seed + r * RANK_SEED_STRIDE`` (rank 0: ``seed``)."""


@dataclass
class _TrainState:
    """Everything a PPO run carries from update to update, and what its checkpoint holds besides the policy."""

    optimizer: torch.optim.Optimizer
    critic_optimizer: torch.optim.Optimizer
    """The value head's own Adam, for the critic warm-up."""
    generator: torch.Generator
    """This rank's action sampler."""
    rng: np.random.Generator
    """Draws the minibatch partitions; the same on every rank, so the minibatches are the global ones."""
    start_policy: nn.Module | None
    """The KL leash's frozen copy of the starting policy (None without the leash)."""
    window: deque[EpisodeRecord] = field(default_factory=lambda: deque(maxlen=EPISODE_WINDOW))
    update: int = 0
    global_step: int = 0
    warmed: int = 0
    """Critic warm-up updates done."""
    start_hidden: torch.Tensor | None = None
    """The start policy's GRU state, carried over the rollouts."""


def train_ppo(
    agent: Agent,
    env: VecEnv | Sequence[VecEnv],
    config: PPOConfig,
    total_steps: int,
    out_dir: str | Path,
    resume: bool = False,
    writer: SummaryWriter | None = None,
    progress: bool = True,
    callback: Callable[[int, int], None] | None = None,
    callback_every: int = 0,
) -> dict[str, Any]:
    """Fine-tune ``agent.policy`` with recurrent PPO on ``env`` for at least ``total_steps`` env steps.

    ``env`` may be several vector envs, stepped as pipelined groups (:class:`RolloutCollector`). Under
    torchrun it is this rank's equal share of the envs and ``total_steps`` counts every rank's steps
    (DD-PPO, module docstring): one update is ``world_size * num_envs * num_steps`` steps.

    ``agent.encoder`` must be frozen (``Agent(freeze_encoder=True)``): it runs in eval mode under no-grad,
    is not given to the optimiser, and its weights are bitwise unchanged afterwards. With ``resume`` the run
    continues from ``<out_dir>/checkpoints/ppo_last.pt`` if it exists (and starts fresh if not); without it
    an existing checkpoint is an error rather than silently overwritten. Returns a summary: ``updates``,
    ``global_step``, ``checkpoint`` (path), ``episodes`` (count finished in this call), ``episode_return`` /
    ``success`` / ``spl`` (means over the last :data:`EPISODE_WINDOW` episodes, NaN if none) and ``stats``
    (the last update's losses and diagnostics).
    """
    if not agent.freeze_encoder:
        raise ValueError("train_ppo: Stage 3 fine-tunes the policy only; build the Agent with freeze_encoder=True")
    if total_steps < 1:
        raise ValueError(f"total_steps: expected >= 1, got {total_steps}")
    ctx = context()
    num_envs = env.num_envs if isinstance(env, VecEnv) else sum(group.num_envs for group in env)
    global_envs = _check_env_shares(num_envs, config.num_minibatches, ctx, agent.policy.actor.weight.device)
    batch_size = global_envs * config.num_steps
    num_updates = math.ceil(total_steps / batch_size)
    ckpt_path = Path(out_dir) / CHECKPOINT_NAME
    state = _start_state(agent, config, ctx, num_updates, f"({total_steps} steps of {batch_size})")
    _resume_or_refuse(agent, state, ckpt_path, resume, ctx)

    encoder_was_training = agent.encoder.training
    agent.encoder.eval()  # frozen also means no BatchNorm statistics updates
    rollouts = _Rollouts(agent, env, config, state.generator, ctx, env_offset=ctx.rank * num_envs)
    rollouts.restart(state.update + state.warmed)
    stats: dict[str, float] = {}
    finished = 0
    bar = _progress_bar(progress and ctx.main, num_updates, state.update)
    writer = writer if ctx.main else None
    try:
        while state.update == 0 and state.warmed < config.critic_warmup_updates:
            _critic_warmup(agent, state, rollouts, config, writer)
            if state.warmed == config.critic_warmup_updates or state.warmed % config.checkpoint_interval == 0:
                _checkpoint(ckpt_path, agent, state, config, ctx, rollouts, more=True)
        for update in range(state.update, num_updates):
            set_learning_rates(state.optimizer, config, update, num_updates)
            episodes, stats = _ppo_iteration(agent, state, rollouts, config, ctx, update, ckpt_path)
            finished += len(episodes)
            _report(writer, bar, stats, episodes, state)
            state.update = update + 1
            if state.update % config.checkpoint_interval == 0 or state.update == num_updates:
                _checkpoint(ckpt_path, agent, state, config, ctx, rollouts, more=state.update < num_updates)
            if callback is not None and ((callback_every and state.update % callback_every == 0)
                                         or state.update == num_updates):
                callback(state.update, state.global_step)
    finally:
        agent.encoder.train(encoder_was_training)
        if bar is not None:
            bar.close()
    return {"updates": num_updates, "warmup_updates": state.warmed, "global_step": state.global_step,
            "checkpoint": str(ckpt_path), "episodes": finished, **_episode_means(state.window), "stats": stats}


def _start_state(agent: Agent, config: PPOConfig, ctx: DistContext, num_updates: int, run: str) -> _TrainState:
    """A fresh run's optimisers, sampler, minibatch RNG and (with the KL leash) frozen start policy."""
    optimizer = make_optimizer(agent.policy, config)
    if config.actor_warmup_updates > num_updates:
        raise ValueError(f"actor_warmup_updates = {config.actor_warmup_updates} is longer than the run's "
                         f"{num_updates} updates {run}")
    # The start policy, for the KL leash: a frozen copy of the policy PPO begins from (saved in the checkpoint,
    # so a resumed run is leashed to the same policy), replayed over each rollout with its own GRU state.
    start_policy = _frozen_copy(agent.policy) if config.kl_to_start_coef > 0 else None
    critic_optimizer = torch.optim.Adam(critic_parameters(agent.policy), lr=config.critic_warmup_lr,
                                        eps=config.adam_eps)
    generator = torch.Generator(device=agent.policy.actor.weight.device).manual_seed(
        config.seed + ctx.rank * RANK_SEED_STRIDE)
    return _TrainState(optimizer, critic_optimizer, generator, np.random.default_rng(config.seed), start_policy)


def _resume_or_refuse(agent: Agent, state: _TrainState, path: Path, resume: bool, ctx: DistContext) -> None:
    """Continue from ``path`` (with ``resume``), refuse to overwrite it (without), then hand every rank
    rank 0's policy (DD-PPO: one set of weights, kept equal by identical steps)."""
    if ctx.distributed:
        _check_same_encoder(agent.encoder)  # before the resume's own encoder check: every rank raises alike
    exists = broadcast_object(path.exists())  # rank 0's view decides, so every rank takes one branch
    if exists and not resume:
        raise CheckpointError(f"{path}: a PPO checkpoint exists; pass resume=True or use another out_dir")
    if resume and exists:
        _restore(path, agent, state, ctx.rank)
    broadcast_module(agent.policy)


class _Rollouts:
    """The rollout collector with this rank's env seeds and, under torchrun, DD-PPO's straggler preemption."""

    def __init__(self, agent: Agent, env: VecEnv | Sequence[VecEnv], config: PPOConfig, generator: torch.Generator,
                 ctx: DistContext, env_offset: int) -> None:
        self.preemption = _preemption(config, ctx)
        self.collector = RolloutCollector(agent, env, config.num_steps, generator)
        self.seed = config.seed + env_offset  # rank r's envs are the global envs r * n .. r * n + n - 1

    def restart(self, offset: int) -> None:
        """Restart every env's episode, seeded ``seed + offset`` (what a resume from here does too)."""
        self.collector.reset(seed=self.seed + offset)

    def collect(self) -> tuple[Rollout, list[EpisodeRecord]]:
        return self.collector.collect() if self.preemption is None else self.preemption.collect(self.collector)


def _critic_warmup(agent: Agent, state: _TrainState, rollouts: _Rollouts, config: PPOConfig,
                   writer: SummaryWriter | None) -> None:
    """One value-only update on Monte Carlo targets (module docstring, critic warm-up)."""
    rollout, _ = rollouts.collect()
    gae = compute_gae(rollout.rewards, rollout.values, rollout.masks, rollout.last_value, rollout.last_mask,
                      config.gamma, 1.0, bootstrap=rollout.bootstrap)
    warm = value_only_update(agent.policy, state.critic_optimizer, rollout, gae.returns, config, state.rng)
    state.warmed += 1
    if writer is not None:
        writer.add_scalar("warmup/value_loss", warm["value_loss"], state.warmed)
        writer.add_scalar("warmup/explained_variance", warm["explained_variance"], state.warmed)


def _ppo_iteration(agent: Agent, state: _TrainState, rollouts: _Rollouts, config: PPOConfig, ctx: DistContext,
                   update: int, ckpt_path: Path) -> tuple[list[EpisodeRecord], dict[str, float]]:
    """One PPO update: a rollout (every rank's counted), GAE, the KL leash's start log-probabilities and the
    epochs; the episodes finished (every rank's) and the update's statistics."""
    rollout, episodes = rollouts.collect()
    steps, episodes = _gather_rollout_counts(rollout, episodes, ctx)
    state.global_step += steps
    state.window.extend(episodes)
    gae = compute_gae(rollout.rewards, rollout.values, rollout.masks, rollout.last_value, rollout.last_mask,
                      config.gamma, config.gae_lambda, bootstrap=rollout.bootstrap)
    start_log_probs = None
    if state.start_policy is not None:
        start_log_probs, state.start_hidden = _start_log_probs(state.start_policy, rollout, state.start_hidden)
    stats = ppo_update(agent.policy, state.optimizer, rollout, gae.advantages, gae.returns, config, state.rng,
                       start_log_probs)
    _check_finite(stats, update + 1, ckpt_path)
    return episodes, stats


def _report(writer: SummaryWriter | None, bar: Any, stats: dict[str, float], episodes: list[EpisodeRecord],
            state: _TrainState) -> None:
    """TensorBoard scalars and the progress bar after an update."""
    episode_means = _episode_means(state.window)
    if writer is not None:
        _log(writer, stats, episodes, episode_means, state.global_step)
    if bar is not None:
        bar.update(1)
        bar.set_postfix(ret=f"{episode_means['episode_return']:.2f}", kl=f"{stats['approx_kl']:.4f}")


def _checkpoint(path: Path, agent: Agent, state: _TrainState, config: PPOConfig, ctx: DistContext,
                rollouts: _Rollouts, more: bool) -> None:
    """Checkpoint, then (``more`` updates to come) restart the episodes exactly as a run resumed from this
    checkpoint will."""
    _save(path, agent, state, config, ctx)
    if more:
        rollouts.restart(state.update + state.warmed)


def _check_finite(stats: dict[str, float], update: int, ckpt_path: Path) -> None:
    """Stop on a NaN or infinite loss before the update is counted or saved: the last checkpoint stays the
    last good state, and the stage is not marked done."""
    bad = [k for k in ("policy_loss", "value_loss", "entropy", "kl_to_start") if not math.isfinite(stats.get(k, 0.0))]
    if bad:
        raise TrainingError(f"PPO update {update}: {bad[0]} is {stats[bad[0]]} (a non-finite loss); the stage stops "
                            f"here, {ckpt_path} keeps the last good state (lower the learning rate, then --resume)")


def _frozen_copy(policy: nn.Module) -> nn.Module:
    import copy

    frozen = copy.deepcopy(policy).eval()
    frozen.requires_grad_(False)
    return frozen


@torch.no_grad()
def _start_log_probs(start_policy: nn.Module, rollout: Rollout, hidden: torch.Tensor | None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """The start policy's action log-probabilities over ``rollout`` ``[T, N, A]`` and its GRU state after it.

    Its state is carried from rollout to rollout; where the collector restarted the episodes (after each
    checkpoint, so a resumed run too) the first step's mask is 0 and the carried state is not read."""
    if hidden is None:
        hidden = start_policy.initial_hidden(rollout.num_envs)
    out = start_policy.forward_sequence(rollout.features, rollout.goals, rollout.prev_actions, hidden, rollout.masks)
    return torch.log_softmax(out.logits, dim=-1), out.hidden


def _check_env_shares(num_envs: int, num_minibatches: int, ctx: DistContext, device: torch.device) -> int:
    """The global number of envs; a one-line error unless every rank holds as many and can split them into
    ``num_minibatches`` groups (DD-PPO minibatches are unions of one group per rank)."""
    if not ctx.distributed:
        if num_minibatches > num_envs:
            raise ValueError(
                f"num_minibatches={num_minibatches} > num_envs={num_envs}: minibatches hold whole envs"
            )
        return num_envs
    shares = torch.zeros(ctx.world_size, dtype=torch.float64, device=device)
    shares[ctx.rank] = num_envs
    counts = [int(n) for n in all_reduce_sum(shares).tolist()]
    if len(set(counts)) > 1:
        raise ValueError(f"train_ppo: every rank needs the same number of envs under torchrun, got {counts}")
    if num_minibatches > num_envs:
        raise ValueError(
            f"num_minibatches={num_minibatches} > {num_envs} envs per rank ({sum(counts)} envs over "
            f"{ctx.world_size} ranks): every rank splits its own envs into the minibatches; use at most {num_envs}"
        )
    return sum(counts)


def _check_same_encoder(encoder: nn.Module) -> None:
    """Refuse ranks whose frozen encoders differ: rank 0's policy would act on other features there."""
    digests: list[str | None] = [None] * context().world_size
    torch.distributed.all_gather_object(digests, _encoder_digest(encoder))
    if len(set(digests)) > 1:
        raise ValueError("train_ppo: the frozen encoder differs between ranks; load the same encoder weights "
                         "on every rank")


def _preemption(config: PPOConfig, ctx: DistContext) -> RolloutPreemption | None:
    """DD-PPO's straggler preemption when it is asked for and there are ranks to wait for."""
    if config.preempt_threshold is None or not ctx.distributed:
        return None
    return RolloutPreemption.connect(config.preempt_threshold, config.preempt_min_fraction, config.num_steps)


def _gather_rollout_counts(rollout: Rollout, episodes: list[EpisodeRecord],
                           ctx: DistContext) -> tuple[int, list[EpisodeRecord]]:
    """Env steps of this update summed over the ranks, and every rank's finished episodes in rank order."""
    steps = rollout.num_steps * rollout.num_envs
    if not ctx.distributed:
        return steps, episodes
    gathered: list[tuple[int, list[EpisodeRecord]] | None] = [None] * ctx.world_size
    torch.distributed.all_gather_object(gathered, (steps, [tuple(e) for e in episodes]))
    rows = [part for part in gathered if part is not None]
    return sum(n for n, _ in rows), [EpisodeRecord(*e) for _, part in rows for e in part]


def _episode_means(episodes: Iterable[EpisodeRecord]) -> dict[str, float]:
    """Mean return, Success and SPL of the given episodes (NaN where none reports the metric)."""
    rows = list(episodes)

    def mean(values: list[float]) -> float:
        return float(np.mean(values)) if values else float("nan")

    return {
        "episode_return": mean([e.episode_return for e in rows]),
        "episode_length": mean([float(e.length) for e in rows]),
        "success": mean([e.success for e in rows if e.success is not None]),
        "spl": mean([e.spl for e in rows if e.spl is not None]),
    }


def _log(
    writer: SummaryWriter,
    stats: dict[str, float],
    episodes: list[EpisodeRecord],
    window_means: dict[str, float],
    global_step: int,
) -> None:
    """TensorBoard scalars: losses / diagnostics of the update, and the episodes finished in this rollout."""
    for key in ("policy_loss", "value_loss", "entropy"):
        writer.add_scalar(f"losses/{key}", stats[key], global_step)
    for key in ("approx_kl", "clip_fraction", "explained_variance", "grad_norm", "lr", "epochs"):
        writer.add_scalar(f"ppo/{key}", stats[key], global_step)
    if episodes:
        for key, value in _episode_means(episodes).items():
            if not math.isnan(value):
                writer.add_scalar(f"episode/{key}", value, global_step)
    for key in ("success", "spl"):
        if not math.isnan(window_means[key]):
            writer.add_scalar(f"episode/{key}_window", window_means[key], global_step)


def _encoder_digest(encoder: nn.Module) -> str:
    """SHA-256 of the encoder's state (names, shapes, bytes): identifies the features the policy learned on."""
    digest = hashlib.sha256()
    for name, tensor in encoder.state_dict().items():
        digest.update(name.encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def _save(path: Path, agent: Agent, state: _TrainState, config: PPOConfig, ctx: DistContext) -> None:
    """Rank 0 writes the checkpoint, with every rank's sampling-generator state; the others wait for it."""
    rank_states: list[Any] = [None] * ctx.world_size
    if ctx.distributed:
        torch.distributed.all_gather_object(rank_states, state.generator.get_state())
    if not ctx.main:
        barrier()
        return
    extra = {"torch_rng_ranks": rank_states} if ctx.distributed else {}
    save_checkpoint(
        path,
        {
            "kind": "ppo",
            "update": state.update,
            "global_step": state.global_step,
            "policy": agent.policy.state_dict(),
            "optimizer": state.optimizer.state_dict(),
            "critic_optimizer": state.critic_optimizer.state_dict(),
            "warmup_updates": state.warmed,
            "torch_rng": state.generator.get_state(),
            "numpy_rng": state.rng.bit_generator.state,
            "episodes": [list(e) for e in state.window],
            "encoder_digest": _encoder_digest(agent.encoder),
            "config": to_dict(config),
            **({"start_policy": state.start_policy.state_dict()} if state.start_policy is not None else {}),
            **extra,
        },
    )
    barrier()


def _restore(path: Path, agent: Agent, state: _TrainState, rank: int = 0) -> None:
    """Load a :func:`_save` checkpoint into ``agent`` and ``state`` (update and step counters, warm-ups,
    optimisers, RNGs, episode window, start policy).

    Rank ``r > 0`` takes its own sampling-generator state where the checkpoint has one (saved at the same
    or a larger world size), else a fresh stream of its own."""
    saved = load_checkpoint(path)
    if saved.get("kind") != "ppo":
        raise CheckpointError(f"{path}: not a PPO checkpoint (kind={saved.get('kind')!r})")
    if saved["encoder_digest"] != _encoder_digest(agent.encoder):
        raise CheckpointError(f"{path}: saved with a different frozen encoder; resume with the same encoder weights")
    try:
        agent.policy.load_state_dict(saved["policy"])
        state.optimizer.load_state_dict(saved["optimizer"])
        if "critic_optimizer" in saved:
            state.critic_optimizer.load_state_dict(saved["critic_optimizer"])
    except (RuntimeError, ValueError, KeyError) as err:
        first = str(err).strip().splitlines()[0]
        raise CheckpointError(f"{path}: does not match this policy ({first})") from None
    if state.start_policy is not None:
        if "start_policy" not in saved:
            raise CheckpointError(f"{path}: saved without the KL leash's start policy (kl_to_start_coef was 0); "
                                  "resume with the same config or delete the folder's ppo/ to start over")
        state.start_policy.load_state_dict(saved["start_policy"])
    state.update, state.warmed = int(saved["update"]), int(saved.get("warmup_updates", 0))
    rank_states = saved.get("torch_rng_ranks") or []
    if rank == 0:
        state.generator.set_state(saved["torch_rng"])
    elif rank < len(rank_states):
        state.generator.set_state(rank_states[rank])
    else:
        seed = int(saved["config"].get("seed", 0)) + rank * RANK_SEED_STRIDE + state.update + state.warmed
        state.generator.manual_seed(seed)
    state.rng.bit_generator.state = saved["numpy_rng"]
    state.window.extend(EpisodeRecord(*row) for row in saved["episodes"])
    state.global_step = int(saved["global_step"])


def _progress_bar(enabled: bool, total: int, initial: int) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="ppo", unit="update")


__all__ = ["CHECKPOINT_NAME", "EPISODE_WINDOW", "train_ppo"]
