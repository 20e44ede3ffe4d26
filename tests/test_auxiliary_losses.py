"""Each auxiliary loss (AN-Eq. 4-9) on hand-made tensors with values worked out by hand."""

from __future__ import annotations

import math

import pytest
import torch

from autonav.auxiliary.config import AuxiliaryConfig
from autonav.auxiliary.losses import (
    angular_error_deg,
    depth_l1,
    egomotion_cross_entropy,
    feature_prediction_cosine,
    normals_cosine,
    reconstruction_l1,
    total_loss,
)
from autonav.errors import ConfigError
from autonav.config import from_dict


def test_depth_l1_counts_only_valid_pixels():
    pred = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])
    target = torch.tensor([[[[1.5, 0.0], [3.0, 10.0]]]])
    valid = torch.tensor([[[[True, False], [True, True]]]])
    # |1-1.5| + |3-3| + |4-10| over 3 valid pixels; the invalid one (error 2) is ignored
    assert depth_l1(pred, target, valid).item() == pytest.approx((0.5 + 0.0 + 6.0) / 3)
    none = torch.zeros_like(valid)
    zero = depth_l1(pred.requires_grad_(), target, none)
    assert zero.item() == 0.0
    zero.backward()  # still part of the graph
    assert pred.grad is not None and pred.grad.abs().sum() == 0


def test_normals_cosine_on_known_angles():
    # pixel 0: identical direction (scaled, so normalisation matters) -> cos 1
    # pixel 1: orthogonal -> cos 0 ; pixel 2: opposite -> cos -1 but invalid
    pred = torch.tensor([[[[2.0, 1.0, -1.0]], [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]]]])  # (1, 3, 1, 3)
    target = torch.tensor([[[[1.0, 0.0, 1.0]], [[0.0, 1.0, 0.0]], [[0.0, 0.0, 0.0]]]])
    valid = torch.tensor([[[[True, True, False]]]])
    assert normals_cosine(pred, target, valid).item() == pytest.approx(1.0 - (1.0 + 0.0) / 2)
    total, count = angular_error_deg(pred, target, valid)
    assert count.item() == 2 and total.item() == pytest.approx(0.0 + 90.0, abs=1e-3)
    all_valid = torch.ones_like(valid)
    assert normals_cosine(pred, target, all_valid).item() == pytest.approx(1.0 - (1 + 0 - 1) / 3)


def test_reconstruction_l1():
    pred = torch.zeros(2, 3, 2, 2)
    target = torch.full((2, 3, 2, 2), 0.25)
    target[0, 0, 0, 0] = 1.0
    expected = (23 * 0.25 + 1.0) / 24
    assert reconstruction_l1(pred, target).item() == pytest.approx(expected)


def test_egomotion_cross_entropy_masks_boundaries():
    logits = torch.tensor([[2.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 0.0]])
    action = torch.tensor([0, 2, 1])
    valid = torch.tensor([True, False, True])
    ce0 = -math.log(math.exp(2) / (math.exp(2) + 2))
    ce2 = -math.log(1 / 3)
    assert egomotion_cross_entropy(logits, action, valid).item() == pytest.approx((ce0 + ce2) / 2)
    # the masked pair may carry any label (even an invalid one) without changing the loss
    action_bad = torch.tensor([0, -1, 1])
    assert egomotion_cross_entropy(logits, action_bad, valid).item() == pytest.approx((ce0 + ce2) / 2)
    # and gets no gradient
    lg = logits.clone().requires_grad_()
    egomotion_cross_entropy(lg, action, valid).backward()
    assert lg.grad[1].abs().sum() == 0 and lg.grad[0].abs().sum() > 0
    assert egomotion_cross_entropy(logits, action, torch.zeros(3, dtype=torch.bool)).item() == 0.0


def test_feature_prediction_cosine_detaches_target():
    pred = torch.tensor([[1.0, 0.0], [1.0, 1.0], [3.0, 0.0]], requires_grad=True)
    target = torch.tensor([[2.0, 0.0], [-1.0, -1.0], [0.0, 1.0]], requires_grad=True)
    valid = torch.tensor([True, True, False])
    loss = feature_prediction_cosine(pred, target, valid)
    assert loss.item() == pytest.approx(1.0 - (1.0 + -1.0) / 2)
    loss.backward()
    assert target.grad is None  # the target f(o_t) is detached (AN-Eq. 8)
    assert pred.grad is not None and pred.grad[2].abs().sum() == 0


def test_total_loss_is_weighted_sum():
    losses = {"depth": torch.tensor(2.0), "egomotion": torch.tensor(0.5)}
    assert total_loss(losses, {"depth": 0.5, "egomotion": 4.0}).item() == pytest.approx(3.0)


def test_config_weights_switch_tasks():
    cfg = from_dict(AuxiliaryConfig, {"weights": {"depth": 1.0, "normals": 0.0, "egomotion": 2.0}})
    assert cfg.tasks == ["depth", "egomotion"]
    assert AuxiliaryConfig().lr == 5e-4 and AuxiliaryConfig().batch_size == 32
    with pytest.raises(ConfigError, match="weights.colour: unknown task"):
        from_dict(AuxiliaryConfig, {"weights": {"colour": 1.0}})
    with pytest.raises(ConfigError, match="iterations"):
        from_dict(AuxiliaryConfig, {"iterations": 0})
    with pytest.raises(ConfigError, match="at least one task"):
        from_dict(AuxiliaryConfig, {"weights": {"depth": 0.0}})
