"""Held-out metrics of the auxiliary decoders, and the PNG grid of their predictions.

Metrics are pooled over all held-out pixels / pairs (sums then one division), so a batch with few valid
pixels weighs what its pixels weigh:

* ``depth_l1_m``: mean |D - d| in metres over valid pixels; ``depth_l1_const_m`` the same for a constant
  predictor that always outputs the *training* set's mean depth; ``depth_gain`` = 1 - ratio of the two
  (the goal is >= 0.3, i.e. 30 % lower error than the constant);
* ``normals_deg``: mean angle between predicted and true normals, degrees;
* ``reconstruction_l1``: mean |R - o| on RGB in [0, 1];
* ``egomotion_acc``: accuracy of E over valid pairs (3 classes: chance ~0.33, goal >= 0.8);
* ``prediction_cos``: mean cosine between P's prediction and the true next feature.

A supernet shares BatchNorm statistics across every path it was trained with; before a path is measured,
its statistics are re-estimated on training batches (the SPOS recipe) on a *copy* of the model, so
evaluation never changes the weights or statistics being trained.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor, nn

from autonav.auxiliary.batch import PairBatch, pairs_from_numpy
from autonav.auxiliary.heads import AuxiliaryHeads
from autonav.auxiliary.losses import angular_error_deg, cosine
from autonav.data.shards import FrameShards, ShardStream
from autonav.errors import ConfigError

PAIR_FIELDS = ("rgb", "depth", "normals", "action", "episode_start", "collided")
PREV_FIELDS = ("rgb", "depth")


def depth_far(shards: FrameShards) -> float:
    """The far plane the depth of this store was rendered with (depth inputs are depth / far)."""
    far = shards.provenance.get("sim", {}).get("far")
    if far is None:
        raise ConfigError(f"{shards.root}: index provenance has no sim.far (not an auxiliary frame store)")
    return float(far)


def training_mean_depth(shards: FrameShards) -> float:
    """Mean valid depth (metres) of a store: the constant predictor of the depth baseline."""
    count = shards.stat_sum("depth_count")
    if count <= 0:
        raise ConfigError(f"{shards.root}: no valid depth pixel in the store")
    return shards.stat_sum("depth_sum") / count


def pair_stream(shards: FrameShards, batch_size: int, seed: int, *, shuffle: bool = True,
                epochs: int | None = None, buffer_shards: int = 4) -> ShardStream:
    """A :class:`~autonav.data.shards.ShardStream` with what a :class:`PairBatch` needs."""
    fields = [f for f in PAIR_FIELDS if f in shards.fields]
    missing = [f for f in PAIR_FIELDS[:5] if f not in shards.fields]
    if missing:
        raise ConfigError(f"{shards.root}: frame store lacks field(s) {missing} needed for auxiliary training")
    return shards.stream(batch_size, seed, shuffle=shuffle, epochs=epochs, buffer_shards=buffer_shards,
                         fields=fields, previous=list(PREV_FIELDS))


def encode(model: nn.Module, x: Tensor, arch: Sequence[int] | None) -> Any:
    """One forward of a standalone encoder (``arch`` None) or of one supernet path; an EncoderOutput."""
    return model(x) if arch is None else model(x, list(arch))


def calibrate_batchnorm(model: nn.Module, heads: AuxiliaryHeads, arch: Sequence[int] | None,
                        batches: Sequence[PairBatch]) -> None:
    """Re-estimate every BatchNorm's running statistics (cumulative average) on ``batches``, in place."""
    norms = [m for m in list(model.modules()) + list(heads.modules()) if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms or not batches:
        return
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    heads.train()
    with torch.no_grad():
        for batch in batches:
            out = encode(model, batch.encoder_input(), arch)
            heads.predict_dense(out.feature_map[batch.size:])


def evaluate_auxiliary(
    model: nn.Module,
    heads: AuxiliaryHeads,
    data: FrameShards | str | Path,
    *,
    mean_depth: float,
    arch: Sequence[int] | None = None,
    max_frames: int | None = 512,
    batch_size: int = 64,
    calibration: FrameShards | str | Path | None = None,
    calibration_batches: int = 8,
    calibration_batch_size: int = 32,
    grid_path: str | Path | None = None,
    grid_frames: int = 6,
    mask_collisions: bool = True,
    seed: int = 0,
) -> dict[str, float]:
    """Measure the decoders on held-out frames (module docstring lists the metrics).

    ``model`` is a standalone encoder, or a supernet with ``arch`` naming the path. ``mean_depth`` is the
    training set's mean depth (:func:`training_mean_depth`). With ``calibration`` (training frames), the
    BatchNorm statistics are re-estimated for this path on a copy first. ``grid_path`` writes the PNG.
    """
    data = data if isinstance(data, FrameShards) else FrameShards(data)
    far = depth_far(data)
    was_training = (model.training, heads.training)
    if calibration is not None and calibration_batches > 0:
        calib = calibration if isinstance(calibration, FrameShards) else FrameShards(calibration)
        stream = pair_stream(calib, calibration_batch_size, seed + 7919)
        batches = [pairs_from_numpy(stream.next_batch(), far, mask_collisions) for _ in range(calibration_batches)]
        model, heads = copy.deepcopy(model), copy.deepcopy(heads)
        with torch.random.fork_rng():
            calibrate_batchnorm(model, heads, arch, batches)
    model.eval()
    heads.eval()
    sums = dict.fromkeys(("depth", "depth_const", "depth_px", "angle", "angle_px", "recon", "recon_px",
                          "ego_ok", "pairs", "pred_cos", "frames"), 0.0)
    stream = pair_stream(data, batch_size, seed, shuffle=False, epochs=1)
    grid_written = grid_path is None
    try:
        with torch.no_grad():
            while max_frames is None or sums["frames"] < max_frames:
                np_batch = stream.next_batch()
                if np_batch is None:
                    break
                if max_frames is not None:
                    keep = int(min(len(np_batch["index"]), max_frames - sums["frames"]))
                    np_batch = {k: v[:keep] for k, v in np_batch.items()}
                batch = pairs_from_numpy(np_batch, far, mask_collisions)
                dense = _accumulate(model, heads, batch, arch, far, mean_depth, sums)
                if not grid_written:
                    save_prediction_grid(grid_path, batch, dense, grid_frames)
                    grid_written = True
    finally:
        model.train(was_training[0])
        heads.train(was_training[1])
    return _finish(sums, heads)


def _accumulate(model: nn.Module, heads: AuxiliaryHeads, batch: PairBatch, arch: Sequence[int] | None,
                far: float, mean_depth: float, sums: dict[str, float]) -> dict[str, Tensor]:
    b = batch.size
    out = encode(model, batch.encoder_input(), arch)
    dense = heads.predict_dense(out.feature_map[b:])
    sums["frames"] += b
    if "depth" in dense:
        valid = batch.depth_valid
        true_m = batch.depth[:, 1] * far
        sums["depth"] += float(((dense["depth"] * far - true_m).abs() * valid).sum())
        sums["depth_const"] += float(((true_m - mean_depth).abs() * valid).sum())
        sums["depth_px"] += float(valid.sum())
    if "normals" in dense:
        angle, count = angular_error_deg(dense["normals"], batch.normals, batch.normals_valid)
        sums["angle"] += float(angle)
        sums["angle_px"] += float(count)
    if "reconstruction" in dense:
        sums["recon"] += float((dense["reconstruction"] - batch.rgb[:, 1]).abs().sum())
        sums["recon_px"] += float(batch.rgb[:, 1].numel())
    f_prev, f_t = out.feature[:b], out.feature[b:]
    valid_pairs = batch.pair_valid
    sums["pairs"] += float(valid_pairs.sum())
    if "egomotion" in heads.decoders:
        pred = heads.decoders["egomotion"](out.feature_map[:b], out.feature_map[b:]).argmax(dim=1)
        sums["ego_ok"] += float(((pred == batch.action) & valid_pairs).sum())
    if "prediction" in heads.decoders:
        p = heads.decoders["prediction"](f_prev, batch.action)
        cos = cosine(p, f_t)
        sums["pred_cos"] += float((cos * valid_pairs).sum())
    return dense


def _finish(sums: dict[str, float], heads: AuxiliaryHeads) -> dict[str, float]:
    nan = float("nan")
    result: dict[str, float] = {"frames": sums["frames"], "pairs": sums["pairs"]}
    if "depth" in heads.tasks:
        px = max(sums["depth_px"], 1.0)
        result["depth_l1_m"] = sums["depth"] / px
        result["depth_l1_const_m"] = sums["depth_const"] / px
        result["depth_gain"] = 1.0 - result["depth_l1_m"] / result["depth_l1_const_m"] if sums["depth_const"] else nan
    if "normals" in heads.tasks:
        result["normals_deg"] = sums["angle"] / max(sums["angle_px"], 1.0)
    if "reconstruction" in heads.tasks:
        result["reconstruction_l1"] = sums["recon"] / max(sums["recon_px"], 1.0)
    if "egomotion" in heads.tasks:
        result["egomotion_acc"] = sums["ego_ok"] / sums["pairs"] if sums["pairs"] else nan
    if "prediction" in heads.tasks:
        result["prediction_cos"] = sums["pred_cos"] / sums["pairs"] if sums["pairs"] else nan
    return result


# -- PNG grid -----------------------------------------------------------------------------------------------
_TILE = 96


def _tile(img: np.ndarray) -> np.ndarray:
    """uint8 RGB HxWx3 -> a _TILE-high tile (nearest, so pixels stay visible)."""
    h, w = img.shape[:2]
    scale = max(1, round(_TILE / h))
    return cv2.resize(img, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)


def _depth_rgb(depth01: np.ndarray, valid: np.ndarray) -> np.ndarray:
    img = cv2.applyColorMap((np.clip(depth01, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    img[~valid] = 0
    return img


def _normals_rgb(normals: np.ndarray, valid: np.ndarray) -> np.ndarray:
    n = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-8)
    img = ((n + 1.0) * 127.5).clip(0, 255).astype(np.uint8)
    img[~valid] = 0
    return img


def save_prediction_grid(path: str | Path, batch: PairBatch, dense: dict[str, Tensor], rows: int = 6) -> Path:
    """PNG, one row per held-out frame: input RGB, true|predicted depth, true|predicted normals, reconstruction."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = max(1, min(rows, batch.size))
    columns = ["input"]
    if "depth" in dense:
        columns += ["depth true", "depth pred"]
    if "normals" in dense:
        columns += ["normals true", "normals pred"]
    if "reconstruction" in dense:
        columns += ["recon"]
    lines = []
    # rows spread over the batch (held-out frames come in trajectory order, neighbours look alike)
    for i in np.linspace(0, batch.size - 1, rows).round().astype(int).tolist():
        rgb = (batch.rgb[i, 1].permute(1, 2, 0).numpy() * 255).clip(0, 255).astype(np.uint8)
        valid = batch.depth_valid[i, 0].numpy()
        tiles = [rgb]
        if "depth" in dense:  # true and predicted on one scale per row: 0 .. the row's deepest true pixel
            true = batch.depth[i, 1, 0].numpy()
            top = max(float(true[valid].max()) if valid.any() else 1.0, 1e-3)
            tiles.append(_depth_rgb(true / top, valid))
            tiles.append(_depth_rgb(dense["depth"][i, 0].numpy() / top, np.ones_like(valid)))
        if "normals" in dense:
            nvalid = batch.normals_valid[i, 0].numpy()
            tiles.append(_normals_rgb(batch.normals[i].permute(1, 2, 0).numpy(), nvalid))
            tiles.append(_normals_rgb(dense["normals"][i].permute(1, 2, 0).numpy(), np.ones_like(nvalid)))
        if "reconstruction" in dense:
            rec = dense["reconstruction"][i].permute(1, 2, 0).numpy()
            tiles.append((rec * 255).clip(0, 255).astype(np.uint8))
        lines.append(np.concatenate([_tile(t) for t in tiles], axis=1))
    grid = np.concatenate(lines, axis=0)
    tile_w = grid.shape[1] // len(columns)
    header = np.full((18, grid.shape[1], 3), 255, np.uint8)
    for j, name in enumerate(columns):
        cv2.putText(header, name, (j * tile_w + 3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    image = np.concatenate([header, grid], axis=0)
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write PNG")
    return path
