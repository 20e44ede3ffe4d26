"""Settings of the topological-memory agent: the ``topological:`` section of a experiment YAML.

The agent (seed topological-memory-navigation §3, supplement §5) reuses the experiment config's camera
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

from autonav.config import ConfigValueError, bounded, check_bands, check_bounds
from autonav.envs.config import ImageNavConfig, RewardConfig
from autonav.episodes import BANDS
from autonav.retrain.config import RetrainPPOConfig, ValidationConfig
from autonav.sim.simulator import SimConfig
from autonav.sim.splits import SPLITS
from autonav.topological.demos import MultiGoalDemoConfig
from autonav.topological.goal_head import GoalHeadConfig, check_stop_rule
from autonav.topological.loc_train import LocalizationConfig
from autonav.topological.memory import MemoryConfig
from autonav.topological.navigation import NavigationConfig
from autonav.topological.pairs import PairConfig
from autonav.utils.training import TruncatedBPTTConfig

STAGES: tuple[str, ...] = ("aux", "loc", "il", "dagger", "ppo")
"""F_vis's auxiliary pretraining, the localisation network, imitation learning, DAgger, PPO fine-tuning."""


def _topological_reward() -> RewardConfig:
    # Seed §3.3: lambda (d_{t-1} - d_t) - 0.01 per step. It names no success bonus, but with STOP in the
    # action space and no bonus our PPO runs learned to STOP at once (a return of about 0 beats a weak
    # policy's wandering), so the default adds AN-Eq. 1's bonus for a STOP inside the radius.
    return RewardConfig(slack=-0.01, success_bonus=2.5, progress_scale=1.0)


@dataclass
class TopologicalTaskConfig:
    """The ImageNav task of training rollouts, validation and `autonav eval` for this agent."""

    max_steps: int = bounded(250, ge=1)
    """Episode step limit (the seed uses 500 for 3-5 m episodes; 250 leaves > 4x the shortest path here)."""
    bands: list[str] = field(default_factory=lambda: ["medium"])
    """Difficulty bands of PPO's self-sampled episodes (``medium`` = 3-5 m, the seed's evaluation range)."""
    success_distance: float = bounded(1.0, gt=0.0)
    """STOP within this geodesic distance of the goal is success (seed §4.1: 1 m)."""
    panorama: bool = False
    """Observe 4-camera panoramas (supplement §5.1) instead of one 90-degree view; 4x the render cost."""
    reward: RewardConfig = field(default_factory=_topological_reward)

    def __post_init__(self) -> None:
        check_bounds(self)
        check_bands(self.bands, BANDS)

    def env_config(self, sim: SimConfig) -> ImageNavConfig:
        """ImageNav with the goal picture in RGB-D (so one encoder reads the view and the goal)."""
        if self.panorama:
            sim = dataclasses.replace(sim, hfov=90.0)
        return ImageNavConfig(sim=sim, max_steps=self.max_steps, success_distance=self.success_distance,
                              reward=self.reward, bands=list(self.bands), panorama=self.panorama, goal_depth=True)


@dataclass
class ImitationConfig(TruncatedBPTTConfig):
    """Imitation learning of the navigation module on multi-goal demonstrations (supplement §5.2).

    The truncated-BPTT fields come from :class:`~autonav.utils.training.TruncatedBPTTConfig`: ``lanes``
    demonstrations play side by side, and the GRU state and the graph memory carry over between chunks."""

    iterations: int = bounded(600, ge=1)
    """Policy updates (one truncated-BPTT batch of ``lanes`` demonstrations x ``chunk_len`` steps each)."""
    lr: float = bounded(2.5e-4, gt=0.0)
    weight_decay: float = bounded(1e-3, ge=0.0)
    feature_batch: int = bounded(256, ge=1)
    """Frames per forward when the frozen F_vis / F_CNN features of the demonstrations are precomputed."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class TopologicalDaggerConfig:
    """DAgger after imitation learning (:mod:`autonav.topological.dagger`): rounds of multi-goal mixture
    rollouts, expert labels at every visited state, aggregation with the demonstrations, retraining with the
    imitation trainer (its other settings - chunk length, lanes, weight decay, clipping - come from ``il``)."""

    rounds: int = bounded(2, ge=1)
    """Collection + retraining rounds."""
    demos: int = bounded(32, ge=1)
    """Multi-goal rollouts per round."""
    scenes: int = bounded(16, ge=1, le=len(SPLITS["train"]))
    """They come from the first ``scenes`` ``train`` scenes, in scene-major blocks (as the demonstrations)."""
    goals_per_demo: int = bounded(3, ge=1)
    """Goals searched in a row, without reset, in one rollout."""
    bands: list[str] = field(default_factory=lambda: ["medium"])
    """Each next goal lies at a geodesic distance from the current pose in one of these bands."""
    beta: float = bounded(0.5, ge=0.0, le=1.0)
    """beta_1: the expert's share of executed actions in round 1 (0: pure learner rollouts)."""
    beta_decay: float = bounded(0.5, ge=0.0, le=1.0)
    """beta_i = beta * beta_decay ** (i - 1)."""
    max_steps_per_goal: int = bounded(100, ge=1)
    """A goal not reached within this many steps ends the rollout (a failing learner's hundreds of steps
    against one wall would otherwise outweigh the rest of the aggregate)."""
    temperature: float = bounded(0.0, ge=0.0)
    """The learner's action rule while collecting: 0 its argmax (as `autonav eval` scores it), else sampled."""
    iterations: int = bounded(400, ge=1)
    """Imitation updates on the aggregate after each round."""
    lr: float | None = bounded(None, gt=0.0)
    """Adam learning rate of the retraining (None: ``il.lr``)."""
    workers: int = bounded(2, ge=0)
    """Collection worker processes (one torch thread each; 0 or 1: in the training process)."""
    keep: Literal["best", "last"] = "best"
    """Which policy becomes ``dagger/agent.pt``: the best by validation SPL (the imitation agent included) or
    the last round's."""

    def __post_init__(self) -> None:
        check_bounds(self)
        check_bands(self.bands, BANDS)
        if self.keep not in ("best", "last"):
            raise ConfigValueError("keep", f"expected 'best' or 'last', got {self.keep!r}")


def _ppo_defaults() -> RetrainPPOConfig:
    return RetrainPPOConfig(total_steps=4096, num_envs=2, num_minibatches=2, lr=1e-4, checkpoint_interval=4)


def _validation_defaults() -> ValidationConfig:
    return ValidationConfig(episodes=6, every=300, ppo_every=16, bands=["medium"], episodes_per_scene=3)


@dataclass
class TopologicalConfig:
    """Everything the topological agent adds to a experiment config (module docstring)."""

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
    stop: str = "policy"
    """Who calls STOP: ``policy`` (its own STOP logit) or ``goal_head`` (:mod:`autonav.topological.goal_head`)."""
    goal_head: GoalHeadConfig = field(default_factory=GoalHeadConfig)
    """The goal-reached head, trained at the start of the ``il`` stage (``iterations: 0``: none)."""

    def __post_init__(self) -> None:
        check_stop_rule(self.stop)
        if self.stop == "goal_head" and self.goal_head.iterations == 0:
            raise ConfigValueError("stop", "goal_head needs a trained head (goal_head.iterations >= 1)")

    def capacity(self) -> int:
        """Node slots of the memory tensors: ``memory.max_nodes``, or one per step when unbounded."""
        return self.memory.max_nodes if self.memory.max_nodes is not None else self.task.max_steps + 1


__all__ = ["ImitationConfig", "STAGES", "TopologicalConfig", "TopologicalDaggerConfig", "TopologicalTaskConfig"]
