"""The explicit-sum cosine of the normals and prediction losses against ``F.cosine_similarity``."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from autonav.auxiliary.losses import angular_error_deg, cosine, normals_cosine


def _pair(shape: tuple[int, ...], seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(*shape, generator=g, dtype=torch.float64)
    b = torch.randn(*shape, generator=g, dtype=torch.float64)
    a[0, :, 0, 0] = 0.0  # a zero vector: the eps clamp decides value and gradient
    return a, b


@pytest.mark.parametrize("seed", [0, 1])
def test_same_value_and_gradient_as_cosine_similarity(seed):
    a, b = _pair((3, 3, 5, 4), seed)
    weights = torch.rand(3, 5, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    grads, values = [], []
    for fn in (lambda x, y: F.cosine_similarity(x, y, dim=1, eps=1e-8), cosine):
        x, y = a.clone().requires_grad_(), b.clone().requires_grad_()
        value = fn(x, y)
        (value * weights).sum().backward()
        values.append(value.detach())
        grads.append((x.grad, y.grad))
    # float64 inputs stay float64 in cosine(), so the tolerance is that of float64 round-off
    assert values[1].dtype == torch.float64
    torch.testing.assert_close(values[1], values[0], rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(grads[1][0], grads[0][0], rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(grads[1][1], grads[0][1], rtol=1e-6, atol=1e-7)


def test_fp32_normals_loss_matches_library_loss():
    a, b = (t.float() for t in _pair((4, 3, 16, 16), 3))
    valid = torch.rand(4, 1, 16, 16, generator=torch.Generator().manual_seed(3)) > 0.2
    x1, x2 = a.clone().requires_grad_(), a.clone().requires_grad_()
    ours = normals_cosine(x1, b, valid)
    cos = F.cosine_similarity(x2, b, dim=1, eps=1e-8)
    ref = 1.0 - (cos * valid[:, 0]).sum() / valid.sum()
    ours.backward()
    ref.backward()
    torch.testing.assert_close(ours, ref, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(x1.grad, x2.grad, rtol=1e-5, atol=1e-7)


def test_angular_error_matches_library_cosine():
    a, b = (t.float() for t in _pair((2, 3, 8, 8), 4))
    valid = torch.ones(2, 1, 8, 8, dtype=torch.bool)
    total, count = angular_error_deg(a, b, valid)
    ref = torch.rad2deg(torch.arccos(F.cosine_similarity(a, b, dim=1, eps=1e-8).clamp(-1, 1))).sum()
    assert int(count) == 128
    torch.testing.assert_close(total, ref, rtol=1e-5, atol=1e-3)


def test_vector_below_eps_has_the_library_value():
    a, b = _pair((2, 3, 2, 2), 6)
    b[1, :, 1, 1] *= 1e-10
    torch.testing.assert_close(cosine(a, b), F.cosine_similarity(a, b, dim=1, eps=1e-8))


def test_bf16_inputs_give_an_fp32_loss():
    a, b = _pair((2, 3, 4, 4), 5)
    assert cosine(a.bfloat16(), b.bfloat16()).dtype == torch.float32
