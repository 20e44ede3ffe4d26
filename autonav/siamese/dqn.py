"""stable-baselines3's DQN on the SCNN's reward: the env, the model, and training in resumable chunks.

* :func:`task_env_config` is the ImageNav task of this agent (no STOP, success inside the radius, only the
  sensors the networks read) and :func:`make_env` wraps it in
  :class:`~autonav.siamese.reward.SiameseRewardEnv` with a learned or oracle distance.
* :func:`make_dqn` builds ``DQN("CnnPolicy", ...)`` with the seed's Table 1 values
  (:class:`~autonav.siamese.config.DqnConfig`) and the Q-network of :mod:`autonav.siamese.networks`.
  Epsilon is constant (the seed's 0.6); the target network is a copy made every 10 episodes' worth of steps
  (the seed's "10", see ``DqnConfig.target_update_unit``); the replay buffer stores each observation once
  (``optimize_memory_usage``) and treats the step limit as the end of the episode, which is what the
  success reward assumes (``max_reward`` per step left: a finite horizon).
* :func:`train_dqn` learns in chunks of ``checkpoint_every`` env steps and writes, after each, one
  checkpoint of everything a continuation needs: the online and target networks, the optimiser, the step and
  update counters, the replay buffer, NumPy's and torch's global RNGs (SB3 draws its epsilon-greedy coins
  from NumPy's) and the episode log. SB3's own ``save`` pickles; this one is tensors and plain data, loaded
  with ``weights_only=True``. A resumed run restarts the episode that was interrupted.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from autonav.envs import ImageNavConfig, ImageNavEnv
from autonav.envs.config import SensorConfig
from autonav.episodes import Episode
from autonav.errors import CheckpointError
from autonav.siamese.config import DqnConfig, RewardModelConfig, ShortEpisodeConfig
from autonav.siamese.networks import policy_kwargs
from autonav.siamese.reward import DistanceModel, SiameseRewardEnv
from autonav.sim.simulator import SimConfig
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

CHECKPOINT_KIND = "siamese-dqn"


def task_env_config(sim: SimConfig, task: ShortEpisodeConfig, depth: bool) -> ImageNavConfig:
    """ImageNav as this agent plays it: three actions, success as soon as the simulator finds the agent
    inside ``task.success_distance``, ``task.max_steps`` steps, RGB (and depth) views and goal pictures."""
    return ImageNavConfig(sim=sim, success_distance=task.success_distance, max_steps=task.max_steps,
                          use_stop=False, sensors=SensorConfig(rgb=True, depth=depth), goal_depth=depth,
                          bands=["easy"], shuffle_episodes=True)


def make_env(env_config: ImageNavConfig, episodes: Sequence[Episode], model: DistanceModel,
             reward: RewardModelConfig, inputs: str, split: str = "train") -> SiameseRewardEnv:
    """The DQN's training env: ``episodes`` in random order, rewarded by ``model``."""
    return SiameseRewardEnv(ImageNavEnv(env_config, split, list(episodes)), model, reward, inputs)


def make_dqn(env: Any, config: DqnConfig, spec: dict[str, Any], seed: int, max_steps: int) -> DQN:
    """SB3's DQN with the seed's hyperparameters (module docstring) and the Q-network of ``spec``; ``max_steps``
    is the episode's step limit (the unit of an ``episodes`` target update)."""
    return DQN("CnnPolicy", env, learning_rate=config.lr, buffer_size=config.buffer_size,
               learning_starts=config.learning_starts, batch_size=config.batch_size, tau=1.0, gamma=config.gamma,
               train_freq=config.train_freq, gradient_steps=1,
               target_update_interval=config.target_update_steps(max_steps),
               exploration_fraction=1.0, exploration_initial_eps=config.epsilon,
               exploration_final_eps=config.epsilon, optimize_memory_usage=True,
               replay_buffer_kwargs={"handle_timeout_termination": False}, policy_kwargs=policy_kwargs(spec),
               seed=seed, device="cpu", verbose=0)


class EpisodeLog(BaseCallback):
    """Collects each finished training episode's outcome (success, SPL, return, steps) and moves a bar."""

    def __init__(self, bar: tqdm | None = None) -> None:
        super().__init__()
        self.bar = bar
        self.episodes: list[dict[str, float]] = []
        self._return = 0.0

    def _on_step(self) -> bool:
        self._return += float(self.locals["rewards"][0])
        if self.locals["dones"][0]:
            info = self.locals["infos"][0]
            self.episodes.append({"success": float(bool(info.get("success"))), "spl": float(info.get("spl", 0.0)),
                                  "return": self._return, "steps": float(info.get("steps", 0))})
            self._return = 0.0
        if self.bar is not None:
            self.bar.update(1)
        return True


def _buffer_state(model: DQN) -> dict[str, Any]:
    rb = model.replay_buffer
    assert rb is not None
    return {"observations": torch.from_numpy(rb.observations.copy()), "actions": torch.from_numpy(rb.actions.copy()),
            "rewards": torch.from_numpy(rb.rewards.copy()), "dones": torch.from_numpy(rb.dones.copy()),
            "pos": int(rb.pos), "full": bool(rb.full)}


def _numpy_rng() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
            "cached": float(cached)}


def dqn_state(model: DQN, log: list[dict[str, float]]) -> dict[str, Any]:
    """Everything :func:`load_dqn_state` needs to continue ``model`` (module docstring)."""
    return {"kind": CHECKPOINT_KIND, "policy": model.policy.state_dict(),
            "optimizer": model.policy.optimizer.state_dict(), "num_timesteps": int(model.num_timesteps),
            "n_calls": int(model._n_calls), "n_updates": int(model._n_updates),
            "episode_num": int(model._episode_num), "buffer": _buffer_state(model), "numpy_rng": _numpy_rng(),
            "torch_rng": torch.get_rng_state(), "log": list(log)}


def load_dqn_state(model: DQN, state: dict[str, Any], where: str) -> list[dict[str, float]]:
    """Restore :func:`dqn_state`'s ``state`` into a freshly built ``model``; returns the episode log."""
    if state.get("kind") != CHECKPOINT_KIND:
        raise CheckpointError(f"{where}: not a siamese DQN checkpoint (kind {state.get('kind')!r})")
    try:
        model.policy.load_state_dict(state["policy"])
    except RuntimeError as err:
        raise CheckpointError(f"{where}: the checkpoint's Q-network does not fit this config "
                              f"({str(err).strip().splitlines()[0]}); use another --out") from None
    model.policy.optimizer.load_state_dict(state["optimizer"])
    model.num_timesteps, model._n_calls = int(state["num_timesteps"]), int(state["n_calls"])
    model._n_updates, model._episode_num = int(state["n_updates"]), int(state["episode_num"])
    rb, buf = model.replay_buffer, state["buffer"]
    assert rb is not None
    if tuple(buf["observations"].shape) != rb.observations.shape:
        raise CheckpointError(f"{where}: replay buffer of shape {list(buf['observations'].shape)}, this config "
                              f"makes {list(rb.observations.shape)}; use another --out")
    for key in ("observations", "actions", "rewards", "dones"):
        getattr(rb, key)[...] = buf[key].numpy()
    rb.pos, rb.full = int(buf["pos"]), bool(buf["full"])
    rng = state["numpy_rng"]
    np.random.set_state((rng["name"], rng["keys"].numpy().astype(np.uint32), rng["pos"], rng["has_gauss"],
                         rng["cached"]))
    torch.set_rng_state(state["torch_rng"])
    return list(state.get("log", []))


def train_dqn(model: DQN, total: int, checkpoint: Path, every: int, seed: int = 0, progress: bool = True,
              on_chunk: Callable[[int, list[dict[str, float]]], None] | None = None) -> list[dict[str, float]]:
    """Learn up to ``total`` env steps, continuing ``checkpoint`` if it exists; a checkpoint after every
    ``every`` steps and at the end. Returns the log of every training episode so far."""
    log: list[dict[str, float]] = []
    if checkpoint.is_file():
        log = load_dqn_state(model, load_checkpoint(checkpoint), str(checkpoint))
        model.env.seed(seed + model.num_timesteps)  # the episodes after the interruption, not the first ones again
    bar = tqdm(total=total, initial=min(model.num_timesteps, total), desc="dqn", unit="step",
               disable=not progress, dynamic_ncols=True, leave=False)
    callback = EpisodeLog(bar)
    try:
        while model.num_timesteps < total:
            chunk = min(every, total - model.num_timesteps)
            model.learn(chunk, reset_num_timesteps=False, callback=callback, log_interval=None)
            log += callback.episodes
            callback.episodes = []
            save_checkpoint(checkpoint, dqn_state(model, log))
            if on_chunk is not None:
                on_chunk(model.num_timesteps, log)
    finally:
        bar.close()
    return log


__all__ = ["CHECKPOINT_KIND", "EpisodeLog", "dqn_state", "load_dqn_state", "make_dqn", "make_env",
           "task_env_config", "train_dqn"]
