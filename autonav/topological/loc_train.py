"""Pretraining of the localisation network (F_CNN + F_Loc) on simulator triplets, and its evaluation.

Each iteration takes the next batch of triplets from a seeded :class:`~autonav.data.shards.ShardStream`,
then, by ``config.loss``:

* ``"triplet"`` (seed §3.3): ``L_total = L_triplet + L_classify`` on the embeddings of anchor, positive
  and negative; the encoder, projection and head all learn from both terms.
* ``"infonce"`` (supplement §5.2, unsupervised): the encoder and projection learn only from InfoNCE
  (VGM-Eq. 2) between each anchor and a :func:`panorama_shuffle` of it, the other anchors of the batch being
  the negatives. GraphMemory still needs a *probability* for TM-Eq. 1, so the F_Loc head is fitted with
  ``L_classify`` on the triplet labels -- on detached embeddings, so those labels never reach the encoder.
  (The supplement's PCL prototypes are not implemented; this is its InfoNCE term alone.)

The encoder is trained here and is separate from the navigation encoder F_vis (seed §3.2.2); both
networks are frozen afterwards.

Exact resume: the checkpoint (kind ``localization``, written by :class:`autonav.utils.training.TrainingLoop`
with its own state) holds the weights (with BatchNorm statistics), the Adam state, the stream position,
torch's global RNG state and the training generator (panorama offsets), so ``resume=True`` after an
interruption ends at the same weights as an uninterrupted run. Files under ``out_dir``:
``checkpoint.pt`` (latest, atomic) and ``localization.pt`` (final weights, see :func:`load_localization`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from scipy.stats import rankdata
from torch import Tensor

from autonav.config import ConfigValueError, bounded, check_bounds, seed_field, to_dict
from autonav.data.shards import FrameShards
from autonav.errors import ArchitectureError, CheckpointError, ConfigError
from autonav.policy.agent import observations_to_image
from autonav.topological.localization import (
    LocalizationNet,
    classification_loss,
    info_nce_loss,
    panorama_shuffle,
    triplet_loss,
)
from autonav.topological.pairs import ROLES
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.training import ScalarWriter, StepCallback, TrainingLoop

CHECKPOINT = "checkpoint.pt"
WEIGHTS = "localization.pt"
KIND = "localization"
IMAGE_FIELDS = tuple(f"{role}_{kind}" for role in ROLES for kind in ("rgb", "depth"))
# Settings that change what a step computes: a resumed run must use the values it was started with.
_RESUME_KEYS = ("batch_size", "lr", "margin", "loss", "temperature", "patches", "embed_dim", "buffer_shards", "seed")


@dataclass
class LocalizationConfig:
    """Pretraining of F_CNN + F_Loc (module docstring)."""

    iterations: int = bounded(600, ge=1)
    """Optimiser steps in total (a resumed run continues up to this count)."""
    batch_size: int = bounded(32, ge=1)
    """Triplets per step."""
    lr: float = bounded(5e-4, gt=0.0)
    """Adam learning rate (encoder, projection and head)."""
    margin: float = bounded(0.5, ge=0.0)
    """m of L_triplet; embeddings are unit vectors, so distances lie in [0, 2]."""
    loss: Literal["triplet", "infonce"] = "triplet"
    """``triplet``: L_triplet + L_classify (seed §3.3); ``infonce``: VGM-Eq. 2 on panorama shuffles + L_classify
    for the head only."""
    temperature: float = bounded(0.1, gt=0.0)
    """tau of InfoNCE (VGM-Eq. 2)."""
    patches: int = bounded(8, ge=1)
    """Strips of :func:`panorama_shuffle` for ``infonce`` (12 in the supplement's 252-px panoramas); must
    divide the image width."""
    embed_dim: int = bounded(128, ge=1)
    """d of the embedding e; must match the network's."""
    buffer_shards: int = bounded(4, ge=1)
    """Shards held in memory by the stream; triplets are shuffled within this buffer."""
    checkpoint_every: int = bounded(100, ge=1)
    """Write ``checkpoint.pt`` every this many steps (and at the end)."""
    log_every: int = bounded(20, ge=1)
    """Loss window (history entry, TensorBoard scalars) every this many steps."""
    seed: int = seed_field()
    """Seeds the data order and the panorama offsets."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.loss not in ("triplet", "infonce"):
            raise ConfigValueError("loss", f"expected 'triplet' or 'infonce', got {self.loss!r}")


def triplet_images(batch: Mapping[str, np.ndarray], device: torch.device | str | None = None) -> dict[str, Tensor]:
    """``{role: [B, 4, H, W]}`` encoder inputs of a stream batch (``observations_to_image`` convention)."""
    return {role: observations_to_image({"rgb": batch[f"{role}_rgb"], "depth": batch[f"{role}_depth"][..., None]},
                                        device=device)
            for role in ROLES}


def step_losses(net: LocalizationNet, images: Mapping[str, Tensor], config: LocalizationConfig,
                generator: torch.Generator) -> dict[str, Tensor]:
    """The loss terms of one step for ``config.loss`` (module docstring); their sum is minimised."""
    b = images["anchor"].shape[0]
    if config.loss == "triplet":
        anchor, positive, negative = net.embed(torch.cat([images[r] for r in ROLES])).split(b)
        return {"triplet": triplet_loss(anchor, positive, negative, config.margin),
                "classify": classification_loss(net, anchor, positive, negative)}
    view = panorama_shuffle(images["anchor"], config.patches, generator)
    anchor, shuffled = net.embed(torch.cat([images["anchor"], view])).split(b)
    with torch.no_grad():  # the labels train the head only (unsupervised encoder)
        positive, negative = net.embed(torch.cat([images["positive"], images["negative"]])).split(b)
    return {"infonce": info_nce_loss(anchor, shuffled, config.temperature),
            "classify": classification_loss(net, anchor.detach(), positive, negative)}


def _check_data(shards: FrameShards) -> tuple[int, int]:
    missing = [f for f in IMAGE_FIELDS if f not in shards.fields]
    if missing:
        raise ConfigError(f"{shards.root}: no field(s) {missing} (not a triplet store; see collect_triplets)")
    if shards.image_size is None:
        raise ConfigError(f"{shards.root}: index has no image_size")
    return shards.image_size


def _probe(net: LocalizationNet, image_size: tuple[int, int], root: Path) -> None:
    """One dummy forward in eval mode (BatchNorm untouched, RNG forked) to fail early on a size mismatch."""
    was_training = net.training
    net.eval()
    try:
        with torch.no_grad(), torch.random.fork_rng():
            net.embed(torch.zeros(2, 4, *image_size))
    except (RuntimeError, ValueError) as err:
        raise ArchitectureError(f"{root}: the localisation encoder does not accept 4x{image_size[0]}x{image_size[1]} "
                                f"RGB-D input ({str(err).splitlines()[0]})") from None
    finally:
        net.train(was_training)


def _check_resume(state: dict[str, Any], config: LocalizationConfig, data: FrameShards, path: Path) -> None:
    saved = state.get("config", {})
    now = to_dict(config)
    for key in _RESUME_KEYS:
        if saved.get(key) != now[key]:
            raise CheckpointError(f"{path}: config.{key} was {saved.get(key)!r} when this run started, now "
                                  f"{now[key]!r} (use the original value or a fresh out_dir)")
    if state.get("data_frames") != data.num_frames:
        raise CheckpointError(f"{path}: trained on {state.get('data_frames')} triplets, data now has "
                              f"{data.num_frames} (use the same triplet store)")
    if int(state["iteration"]) > config.iterations:
        raise CheckpointError(f"{path}: checkpoint is at iteration {state['iteration']}, beyond "
                              f"iterations={config.iterations}")


def _load_into(net: LocalizationNet, weights: Mapping[str, Any], path: Path) -> None:
    try:
        net.load_state_dict(weights)
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(f"{path}: localisation weights do not match ({str(err).splitlines()[0]})") from None


def train_localization(
    net: LocalizationNet,
    train: FrameShards,
    config: LocalizationConfig,
    out_dir: str | Path,
    resume: bool = False,
    writer: ScalarWriter | None = None,
    progress: bool = True,
    *,
    callback: StepCallback | None = None,
) -> dict[str, Any]:
    """Train ``net`` in place on the triplet store ``train`` (module docstring); returns a summary dict.

    ``resume=True`` continues from ``out_dir/checkpoint.pt`` when it exists; without it training starts
    from the weights given and overwrites the folder's outputs. ``writer`` receives ``loc/<term>`` scalars
    every ``log_every`` steps. ``callback(iteration, losses)`` runs after every step and may raise to stop
    the run (the last checkpoint stays valid). The summary holds ``iterations``, ``losses`` (last window
    means), ``history``, ``seconds`` and the ``checkpoint`` / ``weights`` paths.
    """
    image_size = _check_data(train)
    if net.embed_dim != config.embed_dim:
        raise ConfigError(f"embed_dim: config has {config.embed_dim}, the network {net.embed_dim}")
    if config.loss == "infonce" and image_size[1] % config.patches:
        raise ConfigError(f"patches: image width {image_size[1]} is not divisible by {config.patches}")
    _probe(net, image_size, train.root)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = next(net.parameters()).device
    net.train()
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    generator = torch.Generator().manual_seed(config.seed)
    stream = train.stream(config.batch_size, config.seed, buffer_shards=config.buffer_shards, fields=IMAGE_FIELDS)
    ckpt_path = out_dir / CHECKPOINT
    loop = TrainingLoop(KIND, ckpt_path, config.iterations, log_every=config.log_every,
                        checkpoint_every=config.checkpoint_every, writer=writer, prefix="loc", progress=progress,
                        desc=f"localization {config.loss}")

    def load(state: dict[str, Any]) -> None:
        _check_resume(state, config, train, ckpt_path)
        _load_into(net, state["model"], ckpt_path)
        try:
            optimizer.load_state_dict(state["optimizer"])
        except (ValueError, KeyError) as err:
            raise CheckpointError(f"{ckpt_path}: optimiser state does not match ({err})") from None
        stream.load_state_dict(state["stream"])
        torch.set_rng_state(state["rng"]["torch"])
        generator.set_state(state["rng"]["generator"])

    if resume:
        loop.resume(load)

    def state() -> dict[str, Any]:
        return {"config": to_dict(config), "data_frames": train.num_frames, "model": net.state_dict(),
                "optimizer": optimizer.state_dict(), "stream": stream.state_dict(),
                "rng": {"torch": torch.get_rng_state(), "generator": generator.get_state()}}

    def step() -> dict[str, float]:
        images = triplet_images(stream.next_batch(), device)
        optimizer.zero_grad(set_to_none=True)
        losses = step_losses(net, images, config, generator)
        loss = torch.stack(list(losses.values())).sum()
        loss.backward()
        optimizer.step()
        return {k: float(v.detach()) for k, v in losses.items()} | {"total": float(loss.detach())}

    began = time.perf_counter()
    loop.run(step, state, callback=callback)
    seconds = time.perf_counter() - began

    weights_path = out_dir / WEIGHTS
    save_checkpoint(weights_path, {
        "model": net.state_dict(), "feature_dim": net.feature_dim, "embed_dim": net.embed_dim,
        "hidden_dim": net.hidden_dim, "iterations": config.iterations, "config": to_dict(config)})
    return {"iterations": config.iterations, "losses": loop.last, "history": loop.history, "seconds": seconds,
            "checkpoint": str(ckpt_path), "weights": str(weights_path)}


def load_localization(net: LocalizationNet, path: str | Path) -> LocalizationNet:
    """Load ``localization.pt`` (from :func:`train_localization`) into ``net``, checking its dimensions."""
    path = Path(path)
    state = load_checkpoint(path)
    for name in ("feature_dim", "embed_dim", "hidden_dim"):
        if state.get(name) != getattr(net, name):
            raise CheckpointError(f"{path}: {name} is {state.get(name)!r}, the network has {getattr(net, name)}")
    _load_into(net, state["model"], path)
    return net


def roc_auc(positive_scores: np.ndarray, negative_scores: np.ndarray) -> float:
    """Area under the ROC curve = P(score of a random positive > that of a random negative), ties count 1/2."""
    n_pos, n_neg = len(positive_scores), len(negative_scores)
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(np.concatenate([positive_scores, negative_scores]))  # average ranks for ties
    return float((ranks[:n_pos].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def evaluate_localization(net: LocalizationNet, shards: FrameShards, threshold: float = 0.5,
                          batch_size: int = 64) -> dict[str, float]:
    """Held-out metrics of F_Loc and of the embedding on every triplet of ``shards`` (eval mode, no grad).

    ``accuracy``: F_Loc > ``threshold`` on (anchor, positive) and <= on (anchor, negative), over all 2N
    pairs (chance 0.5); ``positive_accuracy`` / ``negative_accuracy``: the same per class; ``auc``: ROC AUC
    of F_Loc's probability; ``mean_positive_prob`` / ``mean_negative_prob``; ``triplet_accuracy``: fraction
    with d(a, p) < d(a, n); ``mean_positive_distance`` / ``mean_negative_distance`` (embedding space).
    """
    _check_data(shards)
    stream = shards.stream(batch_size, 0, shuffle=False, epochs=1, fields=IMAGE_FIELDS)
    pos_p, neg_p, d_pos, d_neg = [], [], [], []
    device = next(net.parameters()).device
    was_training = net.training
    net.eval()
    try:
        with torch.no_grad():
            for batch in stream:
                images = triplet_images(batch, device)
                b = images["anchor"].shape[0]
                anchor, positive, negative = net.embed(torch.cat([images[r] for r in ROLES])).split(b)
                pos_p.append(torch.sigmoid(net.pair_logits(anchor, positive)).cpu().numpy())
                neg_p.append(torch.sigmoid(net.pair_logits(anchor, negative)).cpu().numpy())
                d_pos.append(torch.linalg.vector_norm(anchor - positive, dim=-1).cpu().numpy())
                d_neg.append(torch.linalg.vector_norm(anchor - negative, dim=-1).cpu().numpy())
    finally:
        net.train(was_training)
    p, n = np.concatenate(pos_p).astype(np.float64), np.concatenate(neg_p).astype(np.float64)
    dp, dn = np.concatenate(d_pos).astype(np.float64), np.concatenate(d_neg).astype(np.float64)
    return {
        "triplets": float(len(p)),
        "accuracy": float(((p > threshold).sum() + (n <= threshold).sum()) / (2 * len(p))),
        "positive_accuracy": float((p > threshold).mean()),
        "negative_accuracy": float((n <= threshold).mean()),
        "auc": roc_auc(p, n),
        "mean_positive_prob": float(p.mean()),
        "mean_negative_prob": float(n.mean()),
        "triplet_accuracy": float((dp < dn).mean()),
        "mean_positive_distance": float(dp.mean()),
        "mean_negative_distance": float(dn.mean()),
    }
