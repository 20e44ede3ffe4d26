"""Settings of the search's own stage (`autonav search`, Stage 2): the ``search:`` section of an experiment.

The other sections a search reads (``sim``, ``encoder``, ``frames``, ``auxiliary``, ``demos``) are defined
where the components that share them live, and composed with this one in
:class:`~autonav.experiment.ExperimentConfig`, the root of every run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from autonav.config import bounded, check_bounds
from autonav.utils.training import TruncatedBPTTConfig


@dataclass
class BCSearchConfig(TruncatedBPTTConfig):
    """Stage 2, Algorithm 1: alternate beta updates on D_V (AN-Eq. 12) and policy updates on D_T (AN-Eq. 13).

    ``iterations`` (policy updates), ``chunk_len``, ``lanes``, ``grad_clip`` (of the policy update),
    ``checkpoint_every`` (``stage2/checkpoint.pt``) and ``log_every`` (TensorBoard and the beta history) come
    from :class:`~autonav.utils.training.TruncatedBPTTConfig`. Under ``torchrun`` ``lanes`` is the global batch
    of both steps, shared out lane by lane, so the world size must divide it (:mod:`autonav.search.bc_search`)."""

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
    feature_source: Literal["projection", "map"] = "projection"
    """What the search's policy reads from a path: the supernet's projection f(o_t), trained in Stage 1 by the
    feature-prediction loss (the seed's reading), or the flattened last feature map, so that the policy's first
    layer is the projection and learns the task, as the retrain's BC does (``retrain.feature_source: map``)."""
    derive: Literal["beta", "exhaustive", "evolution"] = "beta"
    """How α* is chosen. ``beta``: Algorithm 1, β updated on D_V by two sampled paths (AN-Eq. 11-12) and its
    argmax taken (AN-Eq. 14). ``exhaustive``: no β step; after the policy has trained on uniform paths
    (AN-Eq. 13), every path of the space is scored by its D_V BC loss through the supernet and the lowest
    wins. ``evolution``: the same score, searched by SPOS's evolution (``evolution_*``) where the space is too
    large to enumerate."""
    score_demos: int = bounded(0, ge=0)
    """Score paths (``exhaustive``, ``evolution``, the random comparison) on the first this many D_V
    demonstrations; 0: all of D_V."""
    evolution_population: int = bounded(20, ge=2)
    """``evolution``: architectures per generation."""
    evolution_generations: int = bounded(10, ge=1)
    """``evolution``: generations (population x generations scores at most, fewer when children repeat)."""

    def __post_init__(self) -> None:
        check_bounds(self)
