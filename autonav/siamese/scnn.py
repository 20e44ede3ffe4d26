"""Training and scoring the SCNN: contrastive updates on balanced pairs, and the seed's measurements.

:class:`ScnnTrainer` runs :class:`autonav.utils.training.TrainingLoop` (resumable, atomic checkpoints,
``weights_only`` loads) around one update: ``batch_size`` pairs from :class:`~autonav.siamese.images.PairSampler`
(half the same place), each pair flipped left-right as a whole half of the time (a mirrored pair is the same
geometry: the seed's flips, without the upside-down ones a ground robot never sees), the dissimilarity of
SR-Eq. 2 and :func:`~autonav.siamese.networks.contrastive_loss`. An epoch is one pair per image (seed: 120
epochs at batch 2 on 89 images: 5 400 updates).

:func:`pair_distances`, :func:`threshold_sweep` and :func:`spearman` are the measurements the stage's
validation and ``benchmarks/evidence/siamese_reward.py`` share. The SCNN file (:func:`save_scnn` /
:func:`load_scnn`) holds the network's spec, its weights and its validation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.errors import CheckpointError
from autonav.siamese.config import ScnnConfig
from autonav.siamese.images import SIMILAR, ImageSet, PairSampler, balanced_pairs, iterate_pairs
from autonav.siamese.networks import SiameseNet, build_scnn, contrastive_loss, images_to_input
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.training import TrainingLoop

KIND = "siamese-scnn"
SCNN_FORMAT = "autonav-siamese-scnn-v1"
THRESHOLDS: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(1, 11))
"""The seed's Table 4 sweep: 0.1 to 1.0."""
NEAR = 5.0
"""Pairs within this geodesic distance (metres) enter the Spearman rho of dissimilarity against distance."""


def network_input(images: ImageSet, inputs: str, far: float) -> torch.Tensor:
    """All views of ``images`` as the SCNN's float ``[N, C, H, W]`` (depth normalised by ``far``)."""
    depth = np.clip(images.depth / far, 0.0, 1.0) if inputs == "rgbd" else None
    return images_to_input(images.rgb, depth)


class ScnnTrainer:
    """The contrastive training of one SCNN on one image set (module docstring)."""

    def __init__(self, net: SiameseNet, images: ImageSet, config: ScnnConfig, far: float, seed: int,
                 out_dir: Path, validation: ImageSet | None = None, progress: bool = True) -> None:
        self.net, self.config, self.seed = net, config, seed
        self.inputs = network_input(images, config.input, far)
        self.sampler = PairSampler(images, config.labels, seed, config.hard_negatives)
        self.validation = (network_input(validation, config.input, far), validation) if validation is not None else None
        self.optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
        steps = math.ceil(len(images) / config.batch_size)
        self.loop = TrainingLoop(KIND, Path(out_dir) / "checkpoint.pt", config.epochs * steps,
                                 log_every=config.log_every, checkpoint_every=config.checkpoint_every,
                                 progress=progress, desc="scnn")

    def step(self) -> dict[str, float]:
        """One contrastive update on this iteration's pairs."""
        pairs, labels = self.sampler.batch(self.loop.iteration, self.config.batch_size)
        flip = np.random.default_rng([self.seed, self.loop.iteration, 1]).random(len(pairs)) < 0.5
        a, b = self.inputs[pairs[:, 0]], self.inputs[pairs[:, 1]]
        mask = torch.as_tensor(flip)[:, None, None, None]
        a, b = torch.where(mask, a.flip(-1), a), torch.where(mask, b.flip(-1), b)
        self.net.train()
        distance = self.net(a, b)
        y = torch.as_tensor(labels)
        loss = contrastive_loss(distance, y, self.config.margin)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        same, d = y == SIMILAR, distance.detach()
        return {"loss": float(loss.detach()), "d_similar": float(d[same].mean()) if same.any() else math.nan,
                "d_dissimilar": float(d[~same].mean()) if (~same).any() else math.nan}

    def state(self) -> dict[str, Any]:
        return {"model": self.net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])

    def validate(self, iteration: int) -> dict[str, float]:
        if self.validation is None:
            return {}
        inputs, images = self.validation
        return scnn_scores(self.net, inputs, images, self.config)

    def run(self) -> TrainingLoop:
        """Train to the end (continuing the checkpoint if any); the loop holds the log and validations."""
        self.loop.resume(self.load)
        self.loop.run(self.step, self.state, self.validate if self.validation is not None else None)
        return self.loop


# -- measurements -----------------------------------------------------------------------------------------
def embeddings(net: SiameseNet, inputs: torch.Tensor, batch: int = 256) -> torch.Tensor:
    """``f(x)`` of every view, ``[N, E]`` (eval mode, no gradient)."""
    net.eval()
    with torch.no_grad():
        return torch.cat([net.embed(inputs[i:i + batch]) for i in range(0, len(inputs), batch)])


def pair_distances(net: SiameseNet, inputs: torch.Tensor, pairs: np.ndarray,
                   other: torch.Tensor | None = None) -> np.ndarray:
    """Dissimilarity of each pair ``(i, j)``: view ``i`` of ``inputs`` against view ``j`` of ``other``
    (default ``inputs``), float64 ``[P]``."""
    fa = embeddings(net, inputs)
    fb = fa if other is None else embeddings(net, other)
    out = [torch.linalg.vector_norm(fa[c[:, 0]] - fb[c[:, 1]], dim=1) for c in iterate_pairs(pairs, 4096)]
    return torch.cat(out).double().numpy() if out else np.zeros(0)


def threshold_sweep(distances: np.ndarray, labels: np.ndarray,
                    thresholds: Sequence[float] = THRESHOLDS) -> dict[str, float]:
    """Accuracy of "same place iff d < t" for each threshold ``t`` (the seed's Table 4), ``{str(t): acc}``."""
    same = np.asarray(labels) == SIMILAR
    return {f"{t:.1f}": float(np.mean((np.asarray(distances) < t) == same)) for t in thresholds}


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rho (scipy's; NaN with fewer than 3 pairs or a constant side)."""
    from scipy.stats import spearmanr

    if len(x) < 3 or np.ptp(np.asarray(x)) == 0 or np.ptp(np.asarray(y)) == 0:
        return math.nan
    return float(spearmanr(x, y).statistic)


def near_pairs(images: ImageSet, limit: float = NEAR) -> np.ndarray:
    """Every same-scene pair ``(i < j)`` within ``limit`` geodesic metres."""
    i, j = np.triu_indices(len(images), k=1)
    keep = np.isfinite(images.geodesic[i, j]) & (images.geodesic[i, j] <= limit)
    return np.stack([i[keep], j[keep]], axis=1)


def scnn_scores(net: SiameseNet, inputs: torch.Tensor, images: ImageSet, config: ScnnConfig,
                seed: int = 0) -> dict[str, float]:
    """The validation of the scnn stage: accuracy at the configured threshold sweep, the best threshold,
    and rho of dissimilarity against geodesic distance over the pairs within 5 m (any heading)."""
    pairs, labels = balanced_pairs(images, config.labels, seed)
    sweep = threshold_sweep(pair_distances(net, inputs, pairs), labels)
    best = max(sweep, key=lambda t: sweep[t])
    near = near_pairs(images)
    rho = (spearman(pair_distances(net, inputs, near), images.geodesic[near[:, 0], near[:, 1]]) if len(near)
           else math.nan)
    return {"accuracy_best": sweep[best], "threshold_best": float(best), "rho_within_5m": rho,
            **{f"accuracy@{t}": v for t, v in sweep.items()}}


# -- the SCNN file ----------------------------------------------------------------------------------------
def save_scnn(path: str | Path, net: SiameseNet, spec: Mapping[str, Any], extra: Mapping[str, Any]) -> None:
    """``scnn.pt``: the format, the spec, the weights and ``extra`` (validation, provenance)."""
    save_checkpoint(path, {"format": SCNN_FORMAT, "spec": dict(spec), "model": net.state_dict(), **extra})


def load_scnn(path: str | Path) -> tuple[SiameseNet, dict[str, Any], dict[str, Any]]:
    """``(net, spec, whole file)`` of :func:`save_scnn`'s file; a foreign or mismatched file is one line."""
    state = load_checkpoint(path)
    if state.get("format") != SCNN_FORMAT:
        raise CheckpointError(f"{path}: not an SCNN file (format {state.get('format')!r}, expected {SCNN_FORMAT})")
    spec = dict(state["spec"])
    try:
        net = build_scnn(spec)
        net.load_state_dict(state["model"])
    except (RuntimeError, KeyError, ValueError) as err:
        raise CheckpointError(f"{path}: the SCNN's weights do not fit its spec "
                              f"({str(err).strip().splitlines()[0]})") from None
    return net.eval(), spec, state


__all__ = ["KIND", "NEAR", "SCNN_FORMAT", "ScnnTrainer", "THRESHOLDS", "embeddings", "load_scnn", "near_pairs",
           "network_input", "pair_distances", "save_scnn", "scnn_scores", "spearman", "threshold_sweep"]
