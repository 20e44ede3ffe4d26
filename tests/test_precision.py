"""bf16 autocast: precision names, GroupNorm kept in fp32, and bf16 vs fp32 parity of a Stage 1 step.

Tolerance of the parity test on one fixed batch of the SplitNet baseline encoder + all five heads: every
loss within 1 % (relative) of fp32 and the whole gradient within cosine 0.99 of fp32's (measured: 0.05 %
and 0.998; bf16 keeps 8 mantissa bits, so single ops round at ~0.4 %).
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from autonav.auxiliary.batch import PairBatch
from autonav.auxiliary.config import AuxiliaryConfig
from autonav.auxiliary.trainer import build_heads
from autonav.config import from_dict
from autonav.errors import ConfigError
from autonav.search_space import baseline_architecture, build_encoder
from autonav.utils import precision as prec
from autonav.utils.precision import autocast_context, fp32_modules, resolve_precision


def test_resolve_precision_names():
    assert resolve_precision("fp32") == "fp32" and resolve_precision("bf16") == "bf16"
    assert resolve_precision("auto", "cpu") == ("bf16" if prec.cpu_has_bf16() else "fp32")
    with pytest.raises(ValueError, match="precision: expected one of auto, bf16, fp32"):
        resolve_precision("fp16")


def test_auto_falls_back_to_fp32_without_native_bf16(monkeypatch):
    monkeypatch.setattr(prec, "cpu_has_bf16", lambda: False)
    assert resolve_precision("auto", "cpu") == "fp32"
    assert isinstance(autocast_context("auto", "cpu"), type(autocast_context("fp32")))


def test_config_rejects_unknown_precision():
    with pytest.raises(ConfigError, match="precision"):
        from_dict(AuxiliaryConfig, {"precision": "half"})


def test_autocast_region_and_fp32_groupnorm():
    model = nn.Sequential(nn.Conv2d(4, 8, 3, padding=1), nn.GroupNorm(2, 8), nn.Conv2d(8, 8, 1))
    seen: list[torch.dtype] = []
    model[1].register_forward_hook(lambda m, a, out: seen.append(out.dtype))
    x = torch.randn(2, 4, 8, 8)
    with autocast_context("bf16", "cpu"):
        assert model(x).dtype == torch.bfloat16
        with fp32_modules(model):
            assert model(x).dtype == torch.bfloat16  # the conv after the norm is still bf16
    with autocast_context("fp32", "cpu"):
        assert model(x).dtype == torch.float32
    assert seen == [torch.bfloat16, torch.float32, torch.float32]
    assert len(model[1]._forward_pre_hooks) == 0  # removed on exit


def _fixed_batch(size: int = 16) -> PairBatch:
    g = torch.Generator().manual_seed(1)

    def smooth(c: int) -> torch.Tensor:  # image-like: smooth fields, not white noise
        coarse = torch.rand(size, 2 * c, 8, 8, generator=g)
        return F.interpolate(coarse, size=(64, 64), mode="bilinear").view(size, 2, c, 64, 64)

    ones = torch.ones(size, 1, 64, 64, dtype=torch.bool)
    return PairBatch(rgb=smooth(3), depth=smooth(1), depth_valid=ones,
                     normals=F.normalize(torch.randn(size, 3, 64, 64, generator=g), dim=1), normals_valid=ones,
                     action=torch.randint(0, 3, (size,), generator=g), pair_valid=torch.ones(size, dtype=torch.bool))


def _step(encoder: nn.Module, heads: nn.Module, batch: PairBatch,
          precision: str) -> tuple[dict[str, float], torch.Tensor]:
    encoder.zero_grad(set_to_none=True)
    heads.zero_grad(set_to_none=True)
    with autocast_context(precision, "cpu"), fp32_modules(encoder, heads):
        out = encoder(batch.encoder_input())
        losses = heads.losses(out.feature_map, out.feature, batch)
    assert all(v.dtype == torch.float32 for v in losses.values())
    torch.stack(list(losses.values())).sum().backward()
    params = [p for p in list(encoder.parameters()) + list(heads.parameters()) if p.grad is not None]
    return {k: float(v.detach()) for k, v in losses.items()}, torch.cat([p.grad.flatten() for p in params])


def test_bf16_step_matches_fp32_on_a_fixed_batch():
    torch.manual_seed(0)
    encoder = build_encoder(baseline_architecture(4, 64), 256)
    heads = build_heads(encoder, AuxiliaryConfig(), (64, 64))
    batch = _fixed_batch()
    loss32, grad32 = _step(encoder, heads, batch, "fp32")
    loss16, grad16 = _step(encoder, heads, batch, "bf16")
    for name, value in loss32.items():
        assert loss16[name] == pytest.approx(value, rel=1e-2), name
    assert F.cosine_similarity(grad32, grad16, dim=0) > 0.99
