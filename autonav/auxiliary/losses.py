"""The auxiliary objectives of §3.2 (AN-Eq. 4-9) as pure functions of tensors.

Every loss is a *mean* over the elements it is defined on (valid pixels, valid pairs), so its scale does
not depend on image size or batch size and the lambdas of AN-Eq. 9 stay comparable across settings. A loss
with nothing to average over (no valid pixel, no valid pair) returns a zero that is still connected to the
graph, so ``backward`` works and the optimiser step is a no-op for that head.

Every loss is computed in fp32 whatever the dtype of the predictions, so a bf16 autocast region
(:mod:`autonav.utils.precision`) changes the network's arithmetic, not the objective's.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor

_EPS = 1e-8


def cosine(a: Tensor, b: Tensor, dim: int = 1, eps: float = _EPS) -> Tensor:
    """``F.cosine_similarity(a, b, dim, eps)`` written with explicit sums, computed in fp32.

    Same value (a.b / (max(|a|, eps) max(|b|, eps))) and gradient, but on (B, 3, H, W) normals it is about
    25x faster on a CPU: ``linalg_vector_norm`` over the strided channel axis is what costs, plain sums are
    vectorised. The ``clamp_min`` on the squared norms keeps the gradient of a zero vector finite (zero
    through the norm), as the library's does; for 0 < |v| < eps the library still back-propagates through
    the clamped norm and this does not, a case real normals and features never reach. Inputs below fp32
    are upcast, so a bf16 autocast region still gets an fp32 loss.
    """
    dtype = torch.promote_types(torch.promote_types(a.dtype, b.dtype), torch.float32)
    a, b = a.to(dtype), b.to(dtype)
    inv_a = (a * a).sum(dim).clamp_min(eps * eps).rsqrt()
    inv_b = (b * b).sum(dim).clamp_min(eps * eps).rsqrt()
    return (a * b).sum(dim) * inv_a * inv_b


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    mask = mask.to(values.dtype)
    count = mask.sum()
    return (values * mask).sum() / count.clamp_min(1.0)


def depth_l1(pred: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """AN-Eq. 4: L_D = 1/|V| sum_V |D(f(o_t)) - d_t| over valid pixels V.

    ``pred``, ``target``: (B, 1, H, W); ``valid``: bool, same shape (pixels with a depth reading).
    """
    return _masked_mean((pred.float() - target).abs(), valid)


def normals_cosine(pred: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """AN-Eq. 5: L_S = 1 - mean_V cos(S(f(o_t)), phi_t), the cosine between predicted and true normals.

    ``pred``, ``target``: (B, 3, H, W), need not be unit length (both are normalised here);
    ``valid``: bool (B, 1, H, W) or (B, H, W). AN-Eq. 5 writes a sum over V; the mean keeps it in [0, 2].
    """
    cos = cosine(pred, target)  # (B, H, W)
    if valid.dim() == 4:
        valid = valid[:, 0]
    return 1.0 - _masked_mean(cos, valid)


def reconstruction_l1(pred: Tensor, target: Tensor) -> Tensor:
    """AN-Eq. 6: L_R = 1/|V| sum_V |R(f(o_t)) - o_t|, every RGB pixel being valid."""
    return (pred.float() - target).abs().mean()


def egomotion_cross_entropy(logits: Tensor, action: Tensor, valid: Tensor) -> Tensor:
    """AN-Eq. 7: L_E = -sum_a p(a_t = a) log E(f(o_t), f(o_{t-1}))_a with p one-hot on the taken action.

    ``logits``: (B, A); ``action``: (B,) long; ``valid``: (B,) bool -- pairs across an episode boundary
    (or otherwise unusable) are masked out and do not count in the mean.
    """
    safe_action = torch.where(valid, action, torch.zeros_like(action))
    ce = F.cross_entropy(logits.float(), safe_action, reduction="none")
    return _masked_mean(ce, valid)


def feature_prediction_cosine(pred: Tensor, target: Tensor, valid: Tensor, center: bool = False) -> Tensor:
    """AN-Eq. 8: L_P = 1 - cos(P(f(o_{t-1}), a_t), f(o_t)), averaged over valid pairs.

    The target feature is detached: the predictor has to chase the encoder, the encoder is not pulled
    towards whatever is easy to predict. That alone does not stop a collapse through the *input* side: a
    feature dominated by a constant direction (the projection's bias) makes every cosine 1. With
    ``center``, the mean target feature of the valid pairs is subtracted from both vectors first, so only
    the per-frame part of f(o_t) counts and a constant feature scores no better than chance.
    """
    pred, target = pred.float(), target.detach().float()
    if center:
        weights = valid.to(target.dtype).unsqueeze(1)
        mean = (target * weights).sum(dim=0, keepdim=True) / weights.sum().clamp_min(1.0)
        pred, target = pred - mean, target - mean
    cos = cosine(pred, target)
    return 1.0 - _masked_mean(cos, valid)


def total_loss(losses: Mapping[str, Tensor], weights: Mapping[str, float]) -> Tensor:
    """AN-Eq. 9: L = lambda_D L_D + lambda_S L_S + lambda_R L_R + lambda_E L_E + lambda_P L_P."""
    if not losses:
        raise ValueError("total_loss: no losses given")
    terms = [float(weights[name]) * value for name, value in losses.items()]
    return torch.stack(terms).sum()


def angular_error_deg(pred: Tensor, target: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Sum and count of the per-pixel angle (degrees) between predicted and true normals over ``valid``."""
    cos = cosine(pred, target).clamp(-1.0, 1.0)
    if valid.dim() == 4:
        valid = valid[:, 0]
    angle = torch.rad2deg(torch.arccos(cos))
    return (angle * valid).sum(), valid.sum()
