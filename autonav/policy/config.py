"""The ``demos:`` section of an experiment: the shortest-path demonstrations of :mod:`autonav.policy.demos`.

The search splits them into D_T and D_V (Stage 2), the retrain clones them (its BC stage), so the section
lives with the collector both call.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autonav.config import bounded, check_bands, check_bounds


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
        from autonav.episodes import BANDS  # here, not at import: this module stays light

        check_bands(self.bands, BANDS)
