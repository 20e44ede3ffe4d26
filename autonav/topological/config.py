"""Settings of the topological-memory agent: the ``topological:`` section of a search YAML.

The agent (seed topological-memory-navigation §3, supplement §5) reuses the search config's camera
(``sim``), encoder size (``encoder.feature_dim``) and Stage 1 settings (``frames``, ``auxiliary``) for its
visual encoder F_vis; this section adds what is its own: the ImageNav task it is trained and scored on,
the graph memory, the navigation module, the localisation network's data and training, the multi-goal
demonstrations, imitation learning, PPO and validation. Defaults are sized for 2 CPU cores; the seeds'
values are noted where ours differ.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from autonav.envs.config import ImageNavConfig, RewardConfig
from autonav.episodes import BANDS
from autonav.retrain.config import RetrainPPOConfig, ValidationConfig
from autonav.sim.simulator import SimConfig
from autonav.sim.splits import SPLITS
from autonav.topological.demos import MultiGoalDemoConfig
from autonav.topological.loc_train import LocalizationConfig
from autonav.topological.memory import MemoryConfig
from autonav.topological.navigation import NavigationConfig
from autonav.topological.pairs import PairConfig

STAGES: tuple[str, ...] = ("aux", "loc", "il", "dagger", "ppo")
"""F_vis's auxiliary pretraining, the localisation network, imitation learning, DAgger, PPO fine-tuning."""


def _topological_reward() -> RewardConfig:
    # Seed §3.3: lambda (d_{t-1} - d_t) - 0.01 per step. It names no success bonus, but with STOP in the
    # action space and no bonus our PPO runs learned to STOP at once (a return of about 0 beats a weak
    # policy's wandering), so the default adds Eq. 1's bonus for a STOP inside the radius.
    return RewardConfig(slack=-0.01, success_bonus=2.5, progress_scale=1.0)


@dataclass
class TopologicalTaskConfig:
    """The ImageNav task of training rollouts, validation and `autonav eval` for this agent."""

    max_steps: int = 250
    """Episode step limit (the seed uses 500 for 3-5 m episodes; 250 leaves > 4x the shortest path here)."""
    bands: list[str] = field(default_factory=lambda: ["medium"])
    """Difficulty bands of PPO's self-sampled episodes (``medium`` = 3-5 m, the seed's evaluation range)."""
    success_distance: float = 1.0
    """STOP within this geodesic distance of the goal is success (seed §4.1: 1 m)."""
    panorama: bool = False
    """Observe 4-camera panoramas (supplement §5.1) instead of one 90-degree view; 4x the render cost."""
    reward: RewardConfig = field(default_factory=_topological_reward)

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise ValueError(f"max_steps: expected >= 1, got {self.max_steps}")
        unknown = [b for b in self.bands if b not in BANDS]
        if unknown or not self.bands:
            raise ValueError(f"bands: expected a non-empty subset of {list(BANDS)}, got {self.bands}")
        if self.success_distance <= 0:
            raise ValueError(f"success_distance: expected > 0, got {self.success_distance}")

    def env_config(self, sim: SimConfig) -> ImageNavConfig:
        """ImageNav with the goal picture in RGB-D (so one encoder reads the view and the goal)."""
        if self.panorama:
            sim = dataclasses.replace(sim, hfov=90.0)
        return ImageNavConfig(sim=sim, max_steps=self.max_steps, success_distance=self.success_distance,
                              reward=self.reward, bands=list(self.bands), panorama=self.panorama, goal_depth=True)


@dataclass
class ImitationConfig:
    """Imitation learning of the navigation module on multi-goal demonstrations (supplement §5.2)."""

    iterations: int = 600
    """Policy updates (one truncated-BPTT batch of ``lanes`` demonstrations x ``chunk_len`` steps each)."""
    chunk_len: int = 16
    """Steps per truncated-BPTT chunk; the GRU state and the graph memory carry over between chunks."""
    lanes: int = 8
    """Demonstrations played side by side in a batch."""
    lr: float = 2.5e-4
    weight_decay: float = 1e-3
    grad_clip: float = 1.0
    checkpoint_every: int = 100
    log_every: int = 10
    feature_batch: int = 256
    """Frames per forward when the frozen F_vis / F_CNN features of the demonstrations are precomputed."""

    def __post_init__(self) -> None:
        for name in ("iterations", "chunk_len", "lanes", "checkpoint_every", "log_every", "feature_batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.grad_clip <= 0:
            raise ValueError(f"lr and grad_clip: expected > 0, got {self.lr} and {self.grad_clip}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay: expected >= 0, got {self.weight_decay}")


@dataclass
class TopologicalDaggerConfig:
    """DAgger after imitation learning (:mod:`autonav.topological.dagger`): rounds of multi-goal mixture
    rollouts, expert labels at every visited state, aggregation with the demonstrations, retraining with the
    imitation trainer (its other settings - chunk length, lanes, weight decay, clipping - come from ``il``)."""

    rounds: int = 2
    """Collection + retraining rounds."""
    demos: int = 32
    """Multi-goal rollouts per round."""
    scenes: int = 16
    """They come from the first ``scenes`` ``train`` scenes, in scene-major blocks (as the demonstrations)."""
    goals_per_demo: int = 3
    """Goals searched in a row, without reset, in one rollout."""
    bands: list[str] = field(default_factory=lambda: ["medium"])
    """Each next goal lies at a geodesic distance from the current pose in one of these bands."""
    beta: float = 0.5
    """beta_1: the expert's share of executed actions in round 1 (0: pure learner rollouts)."""
    beta_decay: float = 0.5
    """beta_i = beta * beta_decay ** (i - 1)."""
    max_steps_per_goal: int = 100
    """A goal not reached within this many steps ends the rollout (a failing learner's hundreds of steps
    against one wall would otherwise outweigh the rest of the aggregate)."""
    temperature: float = 0.0
    """The learner's action rule while collecting: 0 its argmax (as `autonav eval` scores it), else sampled."""
    iterations: int = 400
    """Imitation updates on the aggregate after each round."""
    lr: float | None = None
    """Adam learning rate of the retraining (None: ``il.lr``)."""
    workers: int = 2
    """Collection worker processes (one torch thread each; 0 or 1: in the training process)."""
    keep: Literal["best", "last"] = "best"
    """Which policy becomes ``dagger/agent.pt``: the best by validation SPL (the imitation agent included) or
    the last round's."""

    def __post_init__(self) -> None:
        for name in ("rounds", "demos", "scenes", "goals_per_demo", "max_steps_per_goal", "iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.scenes > len(SPLITS["train"]):
            raise ValueError(f"scenes: expected at most {len(SPLITS['train'])} (the train split), got {self.scenes}")
        for name in ("beta", "beta_decay"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: expected a value in [0, 1], got {getattr(self, name)}")
        if self.temperature < 0:
            raise ValueError(f"temperature: expected >= 0, got {self.temperature}")
        if self.lr is not None and self.lr <= 0:
            raise ValueError(f"lr: expected > 0 or null, got {self.lr}")
        if self.workers < 0:
            raise ValueError(f"workers: expected >= 0, got {self.workers}")
        unknown = [b for b in self.bands if b not in BANDS]
        if unknown or not self.bands:
            raise ValueError(f"bands: expected a non-empty subset of {list(BANDS)}, got {self.bands}")
        if self.keep not in ("best", "last"):
            raise ValueError(f"keep: expected 'best' or 'last', got {self.keep!r}")


def _ppo_defaults() -> RetrainPPOConfig:
    return RetrainPPOConfig(total_steps=4096, num_envs=2, num_minibatches=2, lr=1e-4, checkpoint_interval=4)


def _validation_defaults() -> ValidationConfig:
    return ValidationConfig(episodes=6, every=300, ppo_every=16, bands=["medium"], episodes_per_scene=3)


@dataclass
class TopologicalConfig:
    """Everything the topological agent adds to a search config (module docstring)."""

    task: TopologicalTaskConfig = field(default_factory=TopologicalTaskConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    pairs: PairConfig = field(default_factory=PairConfig)
    """Observation triplets for the localisation network (``pairs.seed`` is overwritten by the run's seed)."""
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    demos: MultiGoalDemoConfig = field(default_factory=MultiGoalDemoConfig)
    il: ImitationConfig = field(default_factory=ImitationConfig)
    dagger: TopologicalDaggerConfig = field(default_factory=TopologicalDaggerConfig)
    ppo: RetrainPPOConfig = field(default_factory=_ppo_defaults)
    validation: ValidationConfig = field(default_factory=_validation_defaults)

    def capacity(self) -> int:
        """Node slots of the memory tensors: ``memory.max_nodes``, or one per step when unbounded."""
        return self.memory.max_nodes if self.memory.max_nodes is not None else self.task.max_steps + 1


__all__ = ["ImitationConfig", "STAGES", "TopologicalConfig", "TopologicalDaggerConfig", "TopologicalTaskConfig"]
