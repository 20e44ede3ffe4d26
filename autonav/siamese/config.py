"""Settings of the siamese-reward agent: the ``siamese:`` section of an experiment YAML.

The agent follows the seed ``siamese-reward-mapless-navigation``: a Siamese CNN (SCNN) learns, from a few
images, a dissimilarity between the current view and the goal picture; a DQN then learns image-goal
navigation from the reward ``1 / dissimilarity`` alone (SR-Eq. 4), thresholded so that a goal seen from far
away earns nothing (the seed's Table 4). Defaults are the seed's values where it gives them (noted as
"seed"); the rest are sized so that `autonav retrain --agent siamese-reward` runs in minutes on one core.

No torch here: :mod:`autonav.experiment` imports this module to compose the root config.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from autonav.config import ConfigValueError, bounded, check_bounds, seed_field
from autonav.sim.splits import SPLITS

STAGES: tuple[str, ...] = ("scnn", "dqn")
"""The SCNN's contrastive training, then the DQN on the SCNN's reward."""

Backbone = Literal["seed", "arch"]
"""``seed``: the seed's own network (Table 2 for the SCNN, Table 3 for the Q-network); ``arch``: the
architecture JSON given to `autonav retrain --arch` (a searched encoder or SplitNet)."""
Inputs = Literal["rgb", "rgbd"]
"""What a network reads of a view: RGB (the seed's camera) or RGB-D (what the project's encoders read)."""

INPUT_CHANNELS: dict[str, int] = {"rgb": 3, "rgbd": 4}
"""Channels of one view for each :data:`Inputs` value."""


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ConfigValueError("split", f"expected one of {list(SPLITS)}, got {split!r}")


@dataclass
class ImageSetConfig:
    """Which camera poses the SCNN's images are taken at.

    Images come in groups: a group is an anchor pose (a random navigable point and heading) and
    ``group_size - 1`` more poses within ``group_radius`` metres (geodesic) of it, headed within
    ``yaw_spread`` degrees of the anchor's heading. Why groups: uniform poses almost never see the same
    place, so 89 of them would hold no similar pair at all; a group is what the seed's "goal" images are,
    several shots of one place from nearby.
    """

    images: int = bounded(89, ge=2)
    """Images in the set (seed: 89)."""
    scenes: int = bounded(4, ge=1)
    """Scenes the groups are spread over, the first ones of ``split`` (round robin)."""
    group_size: int = bounded(8, ge=2)
    """Poses per group (the last group may be smaller)."""
    group_radius: float = bounded(2.0, gt=0.0)
    """A group's poses lie within this geodesic distance of its anchor, metres."""
    yaw_spread: float = bounded(45.0, ge=0.0, le=180.0)
    """A group's headings differ from its anchor's by at most this many degrees."""
    split: str = "train"
    """Scene split of the images: ``train`` for the SCNN, ``val`` / ``test`` for its measurements."""

    def __post_init__(self) -> None:
        check_bounds(self)
        _check_split(self.split)
        if self.scenes > len(SPLITS[self.split]):
            raise ConfigValueError("scenes", f"expected an int in [1, {len(SPLITS[self.split])}], got {self.scenes}")


@dataclass
class PairLabelConfig:
    """When two views count as "the same place" (the seed's label Y = 0), decided by the simulator."""

    radius: float = bounded(1.0, gt=0.0)
    """The two camera positions are at most this far apart, geodesic metres."""
    min_overlap: float = bounded(0.4, gt=0.0, le=1.0)
    """And each view sees at least this fraction of the other's pixels (exact reprojection of the rendered
    depth, occlusion included: :func:`autonav.siamese.geometry.view_overlap`)."""
    depth_tolerance: float = bounded(0.1, ge=0.0)
    """A reprojected point is hidden when it lies more than this (metres, plus 5% of its depth) behind the
    surface the other camera renders at that pixel."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class ScnnConfig:
    """The SCNN and its contrastive training (seed §3.2)."""

    backbone: Backbone = "seed"
    """``seed``: four 3x3 convs 16-32-16-8 with one 2x2 max pool, the flat map as the embedding (Table 2);
    ``arch``: the `--arch` encoder, its projection as the embedding."""
    input: Inputs = "rgb"
    """What the SCNN reads of a view (seed: RGB). ``rgbd`` needs the goal picture's depth too."""
    embed_dim: int = bounded(128, ge=1)
    """Embedding size of an ``arch`` backbone (its projection); the seed backbone's is its flat map."""
    epochs: int = bounded(120, ge=1)
    """Passes over the images (seed: 120); one pass draws one pair per image."""
    batch_size: int = bounded(2, ge=1)
    """Pairs per update (seed: 2)."""
    lr: float = bounded(1e-4, gt=0.0)
    """Adam learning rate, constant (seed: 1e-4)."""
    margin: float = bounded(1.0, gt=0.0)
    """Contrastive margin: dissimilar pairs are pushed at least this far apart. 1 puts the seed's threshold
    sweep (0.1 to 1.0) across the whole range."""
    hard_negatives: float = bounded(0.5, ge=0.0, le=1.0)
    """Fraction of dissimilar pairs drawn from the same scene (the rest pair two scenes)."""
    images: ImageSetConfig = field(default_factory=ImageSetConfig)
    """The training images (train scenes)."""
    validation: ImageSetConfig = field(default_factory=lambda: ImageSetConfig(images=48, scenes=2, split="val"))
    """Images of unseen (val) scenes the trained SCNN is scored on at the end of its stage."""
    labels: PairLabelConfig = field(default_factory=PairLabelConfig)
    log_every: int = bounded(100, ge=1)
    checkpoint_every: int = bounded(1000, ge=1)

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.images.split != "train":
            raise ConfigValueError("images.split", f"the SCNN trains on train scenes, got {self.images.split!r}")

    @property
    def in_channels(self) -> int:
        return INPUT_CHANNELS[self.input]


@dataclass
class RewardModelConfig:
    """The reward the DQN learns from (seed SR-Eq. 4 and Table 4)."""

    mode: Literal["learned", "oracle"] = "learned"
    """``learned``: ``1 / d̂`` with ``d̂`` the SCNN's dissimilarity of the view and the goal picture;
    ``oracle``: ``1 / d`` with ``d`` the simulator's geodesic distance to the goal (the comparison's upper
    reference; SR-Eq. 3)."""
    threshold: float = 0.6
    """``learned``: the reward is 0 when ``d̂`` exceeds it (seed Table 4: 0.6 was best). In (0, inf)."""
    max_reward: float = bounded(10.0, gt=0.0)
    """``1 / d`` is capped here (``d`` floored at ``1 / max_reward``), so a perfect match is not infinite."""
    success_reward: float | None = bounded(None, ge=0.0)
    """Reward on the step the simulator reports success, which ends the episode. None: ``max_reward`` for
    each step left before the step limit, what staying at the goal would have earned. Why: a reward that is
    positive on every step makes ending the episode a loss; without this a DQN learns to hover short of
    the success radius. Both reward modes get the same term, so they differ only in ``1 / d``."""

    def __post_init__(self) -> None:
        check_bounds(self)
        check_threshold(self.threshold)


def check_threshold(threshold: object) -> float:
    """The reward threshold as a float in (0, inf); anything else is one :class:`ConfigValueError`."""
    ok = isinstance(threshold, (int, float)) and not isinstance(threshold, bool)
    if not ok or not 0.0 < float(threshold) < float("inf"):  # type: ignore[arg-type]
        raise ConfigValueError("threshold", f"expected a dissimilarity threshold in (0, inf), got {threshold!r}")
    return float(threshold)  # type: ignore[arg-type]


@dataclass
class DqnConfig:
    """stable-baselines3's DQN with the seed's Table 1 as the defaults where it gives a value."""

    gamma: float = bounded(0.999, ge=0.0, le=1.0)
    """Discount (seed: 0.999)."""
    epsilon: float = bounded(0.6, ge=0.0, le=1.0)
    """Exploration rate of epsilon-greedy, constant through training (seed: 0.6)."""
    lr: float = bounded(1e-4, gt=0.0)
    """Learning rate, alpha (seed: 1e-4)."""
    batch_size: int = bounded(4, ge=1)
    """Transitions per update (seed: 4)."""
    target_update: int = bounded(10, ge=1)
    """Copy the online Q-network to the target network every this many ``target_update_unit`` (seed: 10)."""
    target_update_unit: Literal["episodes", "steps"] = "episodes"
    """``episodes``: of ``task.max_steps`` env steps each (the seed's 10 read as episodes, as in the PyTorch DQN
    tutorial whose gamma 0.999 and target update 10 its Table 1 shares; a copy every 10 env steps left our
    Q-values far above any return the task can pay); ``steps``: env steps."""
    steps: int = bounded(20000, ge=1)
    """Env steps of training in total."""
    buffer_size: int = bounded(10000, ge=1)
    """Replay buffer capacity, transitions."""
    learning_starts: int = bounded(200, ge=0)
    """Env steps of random actions before the first update."""
    train_freq: int = bounded(1, ge=1)
    """An update every this many env steps."""
    backbone: Backbone = "seed"
    """``seed``: two 5x5 convs (16, 32) and one linear layer to the Q-values (Table 3), reading the view and
    the goal picture stacked; ``arch``: the `--arch` encoder on the view and on the goal, features joined."""
    input: Inputs = "rgb"
    """What the Q-network reads of the view and of the goal picture (seed: RGB)."""
    feature_dim: int = bounded(128, ge=1)
    """Feature size of an ``arch`` backbone (per image)."""
    eval_epsilon: float | None = bounded(None, ge=0.0, le=1.0)
    """Epsilon of the trained agent's epsilon-greedy actions in `autonav eval` (0: argmax). None: the one of
    ``eval_epsilons`` with the best validation SPL (ties: the smaller). Why not always 0: a memoryless
    deterministic policy that meets an ambiguous view acts the same way every time it sees it, and can turn
    in place or walk a loop forever; a little randomness breaks such loops."""
    eval_epsilons: list[float] = field(default_factory=lambda: [0.0, 0.1, 0.2, 0.3])
    """The candidates validated when ``eval_epsilon`` is None."""
    checkpoint_every: int = bounded(5000, ge=1)
    """Write ``dqn/checkpoint.pt`` (weights, optimiser, replay buffer) every this many env steps."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if not self.eval_epsilons or not all(0.0 <= e <= 1.0 for e in self.eval_epsilons):
            raise ConfigValueError("eval_epsilons", f"expected probabilities in [0, 1], got {self.eval_epsilons}")

    @property
    def in_channels(self) -> int:
        return INPUT_CHANNELS[self.input]

    def target_update_steps(self, max_steps: int) -> int:
        """SB3's ``target_update_interval`` (env steps) of :attr:`target_update`."""
        return self.target_update * (max_steps if self.target_update_unit == "episodes" else 1)


@dataclass
class ShortEpisodeConfig:
    """Short image-goal episodes, start and goal in one room or two (the seed's robot drives to a goal it
    can nearly see). Training, validation and the benchmark draw them alike, each from its own split."""

    min_distance: float = bounded(1.0, gt=0.0)
    """Shortest start-goal geodesic distance, metres."""
    max_distance: float = bounded(3.0, gt=0.0)
    """Longest start-goal geodesic distance, metres."""
    success_distance: float = bounded(0.5, gt=0.0)
    """Success as soon as the agent is this close to the goal (geodesic, metres): the simulator decides."""
    max_steps: int = bounded(200, ge=1)
    """Step limit of an episode (seed Table 1: 200 steps per epoch)."""
    scenes: int = bounded(8, ge=1)
    """Training episodes come from this many train scenes."""
    episodes: int = bounded(400, ge=1)
    """Training episodes drawn up front (played in random order, again and again)."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if not self.max_distance > self.min_distance:
            raise ConfigValueError("max_distance", f"expected > min_distance ({self.min_distance}), "
                                   f"got {self.max_distance}")
        if self.scenes > len(SPLITS["train"]):
            raise ConfigValueError("scenes", f"expected an int in [1, {len(SPLITS['train'])}], got {self.scenes}")


@dataclass
class SiameseValidationConfig:
    """The episodes the trained DQN is validated on at the end of its stage (val scenes)."""

    episodes: int = bounded(20, ge=0)
    """0: no validation."""
    episodes_per_scene: int = bounded(2, ge=1)
    seed: int = seed_field()

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class SiameseConfig:
    """The ``siamese:`` section: the SCNN, the reward, the DQN and the task."""

    scnn: ScnnConfig = field(default_factory=ScnnConfig)
    reward: RewardModelConfig = field(default_factory=RewardModelConfig)
    dqn: DqnConfig = field(default_factory=DqnConfig)
    task: ShortEpisodeConfig = field(default_factory=ShortEpisodeConfig)
    validation: SiameseValidationConfig = field(default_factory=SiameseValidationConfig)


__all__ = ["Backbone", "DqnConfig", "INPUT_CHANNELS", "ImageSetConfig", "Inputs", "PairLabelConfig",
           "RewardModelConfig", "STAGES", "ScnnConfig", "ShortEpisodeConfig", "SiameseConfig",
           "SiameseValidationConfig", "check_threshold"]
