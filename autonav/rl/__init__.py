"""Recurrent PPO for Stage 3 (policy fine-tuning with the searched encoder frozen), and an SB3 extractor.

Layers (STYLE item 4): :mod:`~autonav.rl.config` the settings, :mod:`~autonav.rl.rollout` storage and
collection from SB3 vector envs, :mod:`~autonav.rl.gae` advantages, :mod:`~autonav.rl.ppo` the loss and
update, :mod:`~autonav.rl.trainer` the loop with checkpoints (:func:`train_ppo`), :mod:`~autonav.rl.sb3`
the encoder as an SB3 ``BaseFeaturesExtractor``.
"""

from autonav.rl.config import PPOConfig
from autonav.rl.gae import GAEResult, compute_gae
from autonav.rl.ppo import env_minibatches, explained_variance, make_optimizer, ppo_update
from autonav.rl.rollout import EpisodeRecord, Rollout, RolloutCollector
from autonav.rl.sb3 import SearchedEncoderExtractor
from autonav.rl.trainer import CHECKPOINT_NAME, EPISODE_WINDOW, train_ppo

__all__ = [
    "CHECKPOINT_NAME",
    "EPISODE_WINDOW",
    "EpisodeRecord",
    "GAEResult",
    "PPOConfig",
    "Rollout",
    "RolloutCollector",
    "SearchedEncoderExtractor",
    "compute_gae",
    "env_minibatches",
    "explained_variance",
    "make_optimizer",
    "ppo_update",
    "train_ppo",
]
