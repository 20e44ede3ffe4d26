"""Settings of the target-driven siamese actor-critic: the ``dsac:`` section of an experiment YAML.

The agent (seed ``imitating-shortest-paths-dsac``, after Zhu et al. 2017) is trained on a few fixed scenes
with a few fixed targets each, and scored on those targets (or on new ones near them). It reuses the
experiment's camera and step sizes (``sim``) and the trunk's embedding size (``encoder.feature_dim``); this
section adds what is its own: the scenes and targets, the task, the model, and its three trainers (DAgger,
DAgger + symmetry, A2C). Defaults are sized for one CPU core; the seed's values are noted where ours differ.
No torch here: :mod:`autonav.experiment` imports this module.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from autonav.config import ConfigValueError, bounded, check_bounds, seed_field
from autonav.envs.config import ImageNavConfig, RewardConfig
from autonav.sim.simulator import SimConfig
from autonav.sim.splits import SPLITS

STAGES: tuple[str, ...] = ("dagger", "a2c")
"""DAgger on the shortest-path expert (with or without symmetry), then synchronous A2C. Either may run
alone: ``a2c.start: fresh`` is the seed's A3C baseline, ``a2c.start: dagger`` fine-tunes the DAgger agent."""

HEADS: tuple[str, ...] = ("feedforward", "lstm")
"""Scene-specific heads: Zhu et al.'s feed-forward layers, or the seed's trajectory-aware LSTM (§4.2)."""

FORWARD_RULES: tuple[str, ...] = ("drop", "unswapped")
"""What the symmetry swap does with forward, which has no inverse in the 3-action set
(:mod:`autonav.dsac.symmetry`)."""


@dataclass
class TargetConfig:
    """One fixed target: a pose in a training scene, whose view is the goal picture."""

    scene: int = bounded(0, ge=0)
    """Scene seed in the ``train`` split (``procgen/<seed>``); must be one of ``dsac.scenes``."""
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    """Heading of the goal picture, degrees (0 along +x, counter-clockwise)."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class DSACTaskConfig:
    """The episodes of training, validation and `autonav eval`: a random start, one fixed target.

    Success is reaching the target's position (geodesic distance below ``success_distance``) without a STOP
    action, as in the seed's THOR setup, where an episode ends when the agent reaches the target.
    """

    max_steps: int = bounded(500, ge=1)
    """Episode step limit (the seed's new-target study counts success within 500 steps)."""
    success_distance: float = bounded(0.3, gt=0.0)
    """Reaching within this geodesic distance of the target ends the episode in success (metres)."""
    min_start_distance: float = bounded(1.0, ge=0.0)
    """Starts are at least this far (geodesic, metres) from the target."""
    max_start_distance: float = bounded(0.0, ge=0.0)
    """Starts are at most this far from the target (0: anywhere in the scene's connected free space, the
    seed's rule; THOR scenes are one room, ours have several, so configs may bound it)."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.max_start_distance and self.max_start_distance <= self.min_start_distance:
            raise ConfigValueError("max_start_distance", f"expected 0 or > min_start_distance "
                                   f"({self.min_start_distance}), got {self.max_start_distance}")
        if self.min_start_distance < self.success_distance:
            raise ConfigValueError("min_start_distance", f"expected >= success_distance ({self.success_distance}), "
                                   f"got {self.min_start_distance}")

    def env_config(self, sim: SimConfig) -> ImageNavConfig:
        """ImageNav without STOP, with the goal picture in RGB-D so the siamese trunk reads both alike.

        The env's own reward (AN-Eq. 1) is left at its defaults: A2C replaces it by the seed's target-driven
        reward (:class:`DSACA2CConfig`), DAgger does not use rewards.
        """
        return ImageNavConfig(sim=sim, max_steps=self.max_steps, success_distance=self.success_distance,
                              use_stop=False, reward=RewardConfig(), goal_depth=True)


@dataclass
class DSACModelConfig:
    """The network (seed Fig. 2 and 3): siamese trunk, fusion layer, scene-specific heads."""

    head: Literal["feedforward", "lstm"] = "feedforward"
    """``feedforward`` (Zhu et al.) or ``lstm`` (the seed's trajectory-aware heads, §4.2)."""
    trunk: Literal["trained", "frozen"] = "trained"
    """``frozen``: the trunk's weights never change (the seed freezes an ImageNet ResNet-50; give weights with
    ``trunk_from``, else the frozen trunk is a fixed random projection). ``trained``: end to end."""
    trunk_from: str | None = None
    """A Stage 1 ``encoder.pt`` of the same architecture (e.g. ``RUN/aux/encoder.pt`` of `autonav retrain`)
    to start the trunk from; None: fresh weights from the seed."""
    fusion_dim: int = bounded(256, ge=1)
    """Width of the fusion layer on the two concatenated embeddings (seed: 512)."""
    hidden_dim: int = bounded(128, ge=1)
    """Width of each scene-specific layer, and of its LSTM cell (seed: 512)."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class DSACDaggerConfig:
    """DAgger (Ross et al. 2011) on the shortest-path expert: what :func:`autonav.retrain.shared.run_dagger_stage`
    runs for this agent (seed §5.1; cross-entropy on the expert's action distribution)."""

    rounds: int = bounded(6, ge=1)
    demo_episodes: int = bounded(16, ge=0)
    """Expert-only episodes of the first set (the driver's "demonstrations"), before round 1."""
    episodes: int = bounded(24, ge=1)
    """Episodes per round, dealt round-robin over the targets."""
    beta: float = bounded(0.5, ge=0.0, le=1.0)
    """The expert's share of executed actions in round 1."""
    beta_decay: float = bounded(0.5, ge=0.0, le=1.0)
    """Round ``i`` mixes in the expert with ``beta * beta_decay ** (i - 1)``."""
    max_steps: int = bounded(120, ge=1)
    """Rollouts stop here (a looping learner's steps are labelled, but do not fill the set)."""
    envs: int = bounded(8, ge=1)
    """Episodes played side by side, with one batched forward per step."""
    temperature: float = bounded(1.0, ge=0.0)
    """The learner's action rule in rollouts (0: argmax)."""
    iterations: int = bounded(150, ge=1)
    """Updates per round on the aggregate."""
    batch_size: int = bounded(64, ge=1)
    """Samples per update of a feed-forward head (steps drawn at random from the aggregate)."""
    chunk_len: int = bounded(4, ge=1)
    """LSTM heads: steps per truncated-BPTT chunk (the seed unrolls 5); the state is carried, detached, from
    chunk to chunk."""
    lanes: int = bounded(32, ge=1)
    """LSTM heads: episodes side by side in an update. Consecutive steps of few episodes make correlated
    batches, on which the LSTM heads sat on their starting plateau: on 64 expert episodes, 300 updates left the
    loss at 0.92 with 8 lanes x 8 steps, 0.76 with 16 x 4 and 0.65 with 32 x 4 (feed-forward heads on 64
    random samples: 0.23). So an LSTM update carries 128 samples, twice a feed-forward one."""
    lr: float = bounded(1e-3, gt=0.0)
    grad_clip: float = bounded(1.0, gt=0.0)
    symmetry: bool = False
    """The seed's symmetry (§5.2): swap observation and target with probability ``symmetry_p`` and map each
    action to its inverse."""
    symmetry_p: float = bounded(0.5, ge=0.0, le=1.0)
    forward: Literal["drop", "unswapped"] = "drop"
    """Swapped samples whose expert label is forward only (no inverse): ``drop`` them from the loss, or keep
    them ``unswapped`` (:mod:`autonav.dsac.symmetry`)."""
    keep: Literal["last", "best"] = "last"
    """The kept round (:func:`autonav.retrain.shared.kept_dagger_round`)."""
    checkpoint_every: int = bounded(50, ge=1)
    log_every: int = bounded(25, ge=1)

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class DSACA2CConfig:
    """Synchronous advantage actor-critic over vector envs (the seed trains A3C; §3.4), one env per target
    slot as the seed has one thread per scene-target pair, with its target-driven reward (§3.1)."""

    total_steps: int = bounded(0, ge=0)
    """Env steps in total (0: no A2C stage)."""
    start: Literal["fresh", "dagger"] = "fresh"
    """``fresh``: the A3C baseline from a new network; ``dagger``: fine-tune the DAgger stage's agent."""
    num_envs: int = bounded(8, ge=1)
    """Envs stepped together; env ``i`` plays the targets' ``i mod K``-th (K targets)."""
    num_steps: int = bounded(5, ge=1)
    """Rollout length per update (A3C's t_max: 5)."""
    lr: float = bounded(7e-4, gt=0.0)
    gamma: float = bounded(0.99, gt=0.0, le=1.0)
    value_coef: float = bounded(0.5, ge=0.0)
    entropy_coef: float = bounded(0.01, ge=0.0)
    grad_clip: float = bounded(0.5, gt=0.0)
    success_reward: float = 10.0
    """Reward on reaching the target (seed §3.1: +10)."""
    step_reward: float = -0.01
    """Reward of every step (seed §3.1: -0.01, a time penalty)."""
    validate_every: int = bounded(100, ge=1)
    """Validate every this many updates (and at the end)."""
    checkpoint_every: int = bounded(100, ge=1)
    log_every: int = bounded(20, ge=1)

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class DSACValidationConfig:
    """The fixed episode sets of a run, drawn once from ``seed``: validation (per DAgger round, every
    ``a2c.validate_every`` updates) and the held-out starts `autonav eval` is pointed at."""

    episodes_per_target: int = bounded(4, ge=1)
    eval_episodes_per_target: int = bounded(10, ge=1)
    envs: int = bounded(8, ge=1)
    """Episodes played side by side in validation."""
    seed: int = seed_field()

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class DSACConfig:
    """The ``dsac:`` section (module docstring)."""

    scenes: list[int] = field(default_factory=lambda: [0])
    """Training scenes by seed in the ``train`` split; each gets its own head, in this order."""
    targets_per_scene: int = bounded(4, ge=1)
    """Targets drawn per scene (from ``seed``) when ``targets`` is empty (seed: 5)."""
    targets: list[TargetConfig] = field(default_factory=list)
    """Targets at given poses instead of drawn ones (a pose inside an obstacle is refused)."""
    min_target_depth: float = bounded(0.75, ge=0.0)
    """A drawn target's view must see at least this far (median depth, metres), not a wall at arm's length."""
    task: DSACTaskConfig = field(default_factory=DSACTaskConfig)
    model: DSACModelConfig = field(default_factory=DSACModelConfig)
    dagger: DSACDaggerConfig = field(default_factory=DSACDaggerConfig)
    a2c: DSACA2CConfig = field(default_factory=DSACA2CConfig)
    validation: DSACValidationConfig = field(default_factory=DSACValidationConfig)
    temperature: float = bounded(1.0, ge=0.0)
    """How the trained agent acts in validation and `autonav eval`: sampled from ``softmax(logits / T)``, or
    argmax at 0. Sampling is the default because argmax locks into loops where views look alike: a DAgger agent
    (4 targets, 8 rounds) reached its targets in 95% of held-out episodes sampled and 35% argmax."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if not self.scenes:
            raise ConfigValueError("scenes", "expected at least one training scene")
        train = SPLITS["train"]
        for i, seed in enumerate(self.scenes):
            if seed not in train:
                raise ConfigValueError(f"scenes[{i}]", f"scene seed {seed} is not in the train split "
                                       f"({train.start}-{train.stop - 1})")
        if len(set(self.scenes)) != len(self.scenes):
            raise ConfigValueError("scenes", f"a scene is listed twice: {self.scenes}")
        for i, target in enumerate(self.targets):
            if target.scene not in self.scenes:
                raise ConfigValueError(f"targets[{i}].scene", f"scene {target.scene} has no head: it is not one of "
                                       f"dsac.scenes {self.scenes}")

    def replace(self, **changes: object) -> DSACConfig:
        """A copy with some fields changed (benchmarks vary one setting at a time)."""
        return dataclasses.replace(self, **changes)


__all__ = ["DSACA2CConfig", "DSACConfig", "DSACDaggerConfig", "DSACModelConfig", "DSACTaskConfig",
           "DSACValidationConfig", "FORWARD_RULES", "HEADS", "STAGES", "TargetConfig"]
