"""Settings of a whole search (`autonav search`): one dataclass per stage, composed in :class:`SearchConfig`.

A named search is a YAML file in ``searches/`` whose keys mirror these dataclasses; every field has a
default, so a config lists only what it changes. :func:`load_search_config` validates it (unknown key,
wrong type, out of range -> one-line ``ConfigError`` naming the dotted key) and hands the top-level
``seed`` to every stage that draws random numbers, so one number fixes the whole search.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from autonav.auxiliary.config import AuxiliaryConfig
from autonav.config import bounded, check_bounds, load_config
from autonav.retrain.config import RetrainConfig
from autonav.sim.simulator import SimConfig
from autonav.topological.config import TopologicalConfig
from autonav.utils.training import TruncatedBPTTConfig


@dataclass
class EncoderConfig:
    """Which search space, and the shape of the encoder's input and output."""

    space: Literal["S", "L"] = "S"
    """Auto-Navigator-S (4 cells x 5 ops) or -L (7 layers x 9 ops), seed §3.3."""
    feature_dim: int = bounded(256, ge=1)
    """Size of the flat feature handed to the policy (and to the egomotion/prediction heads)."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class FramesConfig:
    """Stage 1 data: frames from expert and random-walk trajectories (train scenes) plus a val hold-out."""

    train_scenes: int = bounded(8, ge=1)
    """Scenes of the ``train`` split to collect from."""
    train_frames: int = bounded(4000, ge=1)
    """Frames collected from the train scenes in total."""
    val_scenes: int = bounded(2, ge=1)
    """Scenes of the ``val`` split for the held-out frames."""
    val_frames: int = bounded(512, ge=1)
    """Held-out frames in total."""
    workers: int = bounded(2, ge=1)
    """Collection worker processes (one simulator each)."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class DemoConfig:
    """Stage 2 data: shortest-path demonstrations on train scenes, split into D_T and D_V."""

    episodes: int = bounded(160, ge=2)
    """PointNav episodes demonstrated in total (mixed difficulty bands)."""
    scenes: int = bounded(16, ge=1)
    """Train scenes the episodes are spread over."""
    bands: list[str] = field(default_factory=lambda: ["easy", "medium", "hard"])
    """Difficulty bands by geodesic distance (easy 1.5-3 m, medium 3-5 m, hard 5-10 m)."""
    val_fraction: float = bounded(0.3, gt=0.0, lt=1.0)
    """Share of episodes (or of scenes, with ``split_by_scene``) that go to D_V."""
    split_by_scene: bool = False
    """Make D_T and D_V disjoint by scene, not only by episode."""
    action_noise: float = bounded(0.1, ge=0.0, lt=1.0)
    """Probability of taking a random action instead of the expert's; the label stays the expert's
    (DART-style noise, so the policy sees how to recover from off-path states)."""
    max_steps: int = bounded(500, ge=1)
    """Episode step limit while demonstrating."""
    workers: int = bounded(2, ge=1)
    """Collection worker processes."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class BCSearchConfig(TruncatedBPTTConfig):
    """Stage 2, Algorithm 1: alternate beta updates on D_V (AN-Eq. 12) and policy updates on D_T (AN-Eq. 13).

    ``iterations`` (policy updates), ``chunk_len``, ``lanes``, ``grad_clip`` (of the policy update),
    ``checkpoint_every`` (``stage2/checkpoint.pt``) and ``log_every`` (TensorBoard and the beta history) come
    from :class:`~autonav.utils.training.TruncatedBPTTConfig`."""

    warmup_iterations: int = bounded(100, ge=0)
    """Policy-only updates before beta starts to move (beta needs a policy that can tell paths apart)."""
    arch_every: int = bounded(1, ge=1)
    """One beta update after every this many policy updates (the ratio of the two steps)."""
    hidden_size: int = bounded(256, ge=1)
    """GRU state size (SplitNet uses 256)."""
    policy_lr: float = bounded(2.5e-4, gt=0.0)
    """Adam learning rate of the policy (seed §4.1)."""
    policy_betas: tuple[float, float] = (0.5, 0.999)
    """Adam betas of the policy (seed §4.1)."""
    arch_lr: float = bounded(0.03, gt=0.0)
    """Adam learning rate of the architecture logits beta (larger than DARTS's 3e-4: a CPU search makes few
    beta updates, and at 3e-3 beta barely left uniform on the quick budget)."""
    arch_betas: tuple[float, float] = (0.5, 0.999)
    """Adam betas of beta (as DARTS)."""
    arch_weight_decay: float = 1e-3
    """L2 on beta (as DARTS), keeps the logits from running away on a small D_V."""
    eval_random_archs: int = bounded(8, ge=0)
    """At the end, D_V loss of this many uniformly random architectures, for the summary's rank."""

    def __post_init__(self) -> None:
        check_bounds(self)


@dataclass
class SearchConfig:
    """A whole search: data collection, Stage 1 (auxiliary) and Stage 2 (BC search)."""

    seed: int = 0
    """Fixes every random choice of every stage (copied into the stages' own seeds)."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Camera and agent (image size, FOV, step sizes) for every stage."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    auxiliary: AuxiliaryConfig = field(default_factory=AuxiliaryConfig)
    demos: DemoConfig = field(default_factory=DemoConfig)
    search: BCSearchConfig = field(default_factory=BCSearchConfig)
    retrain: RetrainConfig = field(default_factory=RetrainConfig)
    topological: TopologicalConfig = field(default_factory=TopologicalConfig)
    """The topological-memory agent (`autonav retrain --agent topological`), which plugs in a searched encoder."""

    def __post_init__(self) -> None:
        self.auxiliary = dataclasses.replace(self.auxiliary, seed=self.seed)


def config_difference(saved: object, config: SearchConfig) -> tuple[str, Any, Any] | None:
    """The first dotted key on which a run folder's saved ``config.yaml`` (plain data) and ``config`` differ,
    with the saved and the current value; None when the saved document describes ``config``.

    The saved document is read back through the schema first, so a field added to autonav after the folder
    was made compares at its default instead of making every older folder unresumable. A document the
    schema refuses is compared as it is, so the answer still names a key.
    """
    from autonav.config import first_difference, from_dict, to_dict
    from autonav.errors import ConfigError

    current = _plain(to_dict(config))
    try:
        before = _plain(to_dict(from_dict(SearchConfig, saved)))
    except (ConfigError, TypeError, ValueError):
        before = _plain(saved) if isinstance(saved, dict) else saved
    if not isinstance(before, dict):
        return ("<root>", before, current)
    return first_difference(before, current)


def same_config(saved: object, config: SearchConfig) -> bool:
    """Whether a run folder's saved ``config.yaml`` (plain data) describes ``config``."""
    return config_difference(saved, config) is None


def _plain(obj: Any) -> Any:
    """JSON round trip: tuples become lists, as YAML reads them back."""
    import json

    return json.loads(json.dumps(obj, default=str))


def load_search_config(path: str | Path) -> SearchConfig:
    """Read and validate a search YAML (errors name the file and the dotted key)."""
    return load_config(path, SearchConfig)
