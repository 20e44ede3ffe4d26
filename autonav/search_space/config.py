"""The ``encoder:`` section of an experiment: which search space, and the shape of the encoder's output.

The search (which supernet to build), the retrain and the topological agent (the width of the standalone
encoder's feature) all read it, so it lives with the encoders themselves; no torch at import.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from autonav.config import bounded, check_bounds


@dataclass
class EncoderConfig:
    """Which search space, and the shape of the encoder's input and output."""

    space: Literal["S", "L"] = "S"
    """Auto-Navigator-S (4 cells x 5 ops) or -L (7 layers x 9 ops), seed §3.3."""
    feature_dim: int = bounded(256, ge=1)
    """Size of the flat feature handed to the policy (and to the egomotion/prediction heads)."""
    few_shot: bool = False
    """Search with a few-shot supernet: one sub-supernet per candidate of the first layer, each trained only
    on its own paths (Zhao et al. 2021; :class:`autonav.search_space.supernet.FewShotSupernet`). Needs ``search.derive``
    ``exhaustive`` or ``evolution``."""

    def __post_init__(self) -> None:
        check_bounds(self)
