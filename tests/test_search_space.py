"""Ops registry, spaces S and L, candidate shapes, and SplitNet's Table 1 figures."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from autonav.errors import ArchitectureError
from autonav.search_space import (
    L_CANDIDATES,
    S_CANDIDATES,
    LayerSpec,
    baseline_architecture,
    build_encoder,
    build_op,
    count_architectures,
    enumerate_architectures,
    get_op,
    get_space,
    list_ops,
    register_op,
    sample_architectures,
)
from autonav.search_space.ops import _REGISTRY, make_divisible
from autonav.search_space.spaces import SKELETON


# ------------------------------------------------------------------------------------------------ registry


def test_registry_lists_all_candidates_and_rejects_unknown_names() -> None:
    assert set(S_CANDIDATES) | set(L_CANDIDATES) | {"maxpool2x2", "basic3"} == set(list_ops())  # basic3: R18
    assert list_ops("sepconv*") == sorted(n for n in L_CANDIDATES if n.startswith("sepconv"))
    assert get_op("s5e6").name == "sepconv5x5_e6"  # short codes resolve
    with pytest.raises(ArchitectureError, match=r"unknown op 'conv9x9' \(known: basic3, conv1x1, conv3x3"):
        get_op("conv9x9")
    with pytest.raises(ArchitectureError, match="unknown search space 'M'"):
        get_space("M")


def test_register_refuses_duplicates_warns_on_overwrite_and_builds_new_op() -> None:
    with pytest.raises(ValueError, match="already registered"):
        register_op("conv3x3", "zz")(lambda spec: nn.Identity())
    with pytest.raises(ValueError, match="clashes"):
        register_op("my_op", "c3")(lambda spec: nn.Identity())
    try:
        register_op("test_avgpool", "tap")(lambda spec: nn.AvgPool2d(3, spec.stride, 1))
        assert "test_avgpool" in list_ops()
        with pytest.warns(UserWarning, match="overwriting"):
            register_op("test_avgpool", "tap", overwrite=True)(lambda spec: nn.AvgPool2d(3, spec.stride, 1))
        out = build_op("test_avgpool", LayerSpec(8, 8, 2))(torch.zeros(1, 8, 9, 9))
        assert out.shape == (1, 8, 5, 5)
    finally:
        _REGISTRY.pop("test_avgpool", None)


def test_make_divisible_keeps_groupnorm_valid_for_rgb_and_depth_stems() -> None:
    assert [make_divisible(c * e) for c in (1, 3, 4) for e in (3, 6)] == [8, 8, 16, 24, 16, 24]
    assert make_divisible(32 * 3) == 96 and make_divisible(128 * 6) == 768


# ------------------------------------------------------------------------------------------------ spaces


def test_space_sizes_match_the_paper() -> None:
    assert get_space("S").num_choices == [5, 5, 5, 5]
    assert count_architectures("S") == 5**4 == 625
    assert get_space("L").num_choices == [9] * 7
    assert count_architectures("L") == 9**7 == 4_782_969
    archs = list(enumerate_architectures("S"))
    assert len(archs) == len(set(archs)) == 625


def test_seeded_sampling_is_reproducible_and_distinct() -> None:
    a = sample_architectures("L", 50, 7)
    assert a == sample_architectures("L", 50, np.random.default_rng(7))
    assert a != sample_architectures("L", 50, 8)
    assert len(set(a)) == 50 and all(len(x) == 7 and all(0 <= i < 9 for i in x) for x in a)
    with pytest.raises(ValueError, match="distinct"):
        sample_architectures("S", 626, 0)


def test_baseline_is_an_element_of_space_s() -> None:
    arch = baseline_architecture(4)
    assert arch.space == "S" and arch.ops == ("conv7x7", "conv3x3", "conv3x3", "conv3x3")
    assert arch.indices == (4, 2, 2, 2) and arch.to_string() == "S:c7-c3-c3-c3"


# ------------------------------------------------------------------------------------------------ shapes


def _slot_inputs(image: int) -> list[int]:
    """Input side of every skeleton slot for an ``image``-sized input ("same"-padded plan)."""
    sizes, h = [], image
    for _, _, stride, _ in SKELETON:
        sizes.append(h)
        h = (h - 1) // stride + 1
    return sizes


@pytest.mark.parametrize("image", [64, 256])
def test_every_registered_op_has_the_layer_output_shape(image: int) -> None:
    """Timm-style: build every registered op at every skeleton slot and check [B, out, ceil(h/s), ...]."""
    torch.manual_seed(0)
    specs = get_space("L").layer_specs(4)
    for name in list_ops():
        for spec, size in zip(specs, _slot_inputs(image)):
            if name == "maxpool2x2" and spec.stride != 2:
                with pytest.raises(ValueError, match="stride 2"):
                    build_op(name, spec)
                continue
            op = build_op(name, spec)
            with torch.no_grad():
                out = op(torch.randn(1, spec.in_channels, size, size))
            side = size // 2 if name == "maxpool2x2" else (size - 1) // spec.stride + 1
            assert out.shape == (1, spec.out_channels, side, side), (name, spec, size)


@pytest.mark.parametrize("in_channels", [1, 3, 4])
@pytest.mark.parametrize("image", [64, 97])
def test_all_candidates_of_a_stem_agree_for_any_modality_and_odd_sizes(in_channels: int, image: int) -> None:
    """Every candidate of the stride-4 stem gives the same shape, also at an odd side where padding matters."""
    spec = LayerSpec(in_channels, 32, 4)
    shapes = {build_op(n, spec)(torch.zeros(1, in_channels, image, image)).shape for n in L_CANDIDATES + S_CANDIDATES}
    assert shapes == {torch.Size([1, 32, (image - 1) // 4 + 1, (image - 1) // 4 + 1])}


def test_encoder_output_at_64_and_256_and_rejects_wrong_inputs() -> None:
    for image, side in ((64, 2), (256, 8)):
        enc = build_encoder(baseline_architecture(4, image), feature_dim=32)
        out = enc(torch.zeros(2, 4, image, image))
        assert out.feature_map.shape == (2, 128, side, side) and out.feature.shape == (2, 32)
    with pytest.raises(ValueError, match=r"built for input \[B, 4, 256, 256\]"):
        enc(torch.zeros(2, 3, 256, 256))


# ------------------------------------------------------------------------------------------------ Table 1


def test_baseline_reproduces_table1_params_and_macs() -> None:
    """SplitNet at 256×256 RGB: 0.25M params, 208.57M "FLOPs" = MACs incl. bias adds (thop convention)."""
    conv, head = build_encoder(baseline_architecture(3, 256), feature_dim=512).complexity()
    assert conv.params == 245_376 and round(conv.params / 1e6, 2) == 0.25
    assert conv.macs == 208_011_264 and conv.flops == 2 * conv.macs  # torch FlopCounterMode: 2 × MACs
    assert conv.bias_adds == 557_056
    assert conv.macs_with_bias == 208_568_320 and round(conv.macs_with_bias / 1e6, 2) == 208.57
    # the projection is reported on its own: 128*8*8 -> 512
    assert head.params == 8192 * 512 + 512 and head.macs == 8192 * 512


def test_table1_figure_needs_same_padding_and_bias() -> None:
    """Without the bias adds, or with padding 0 on the 3×3 convs, the count misses 208.57M."""
    enc = build_encoder(baseline_architecture(3, 256), feature_dim=1)
    conv, _ = enc.complexity()
    assert round(conv.macs / 1e6, 2) != 208.57
    for module in enc.features.modules():
        if isinstance(module, nn.Conv2d) and module.kernel_size == (3, 3):
            module.padding = (0, 0)
    enc.projection = nn.Linear(128 * 6 * 6, 1)
    unpadded, _ = enc.complexity()
    assert round(unpadded.macs_with_bias / 1e6, 2) == 173.86


def test_a_conv_whose_padding_exceeds_its_input_runs_in_fp32_under_autocast() -> None:
    """oneDNN's bf16 weight gradient of a 128-channel 7x7 conv on a 2x2 map was not deterministic on this
    project's CPU (benchmarks/tools/bf16_conv_determinism.py). SameConv2d runs such convs in fp32: identical, finite
    gradients every call; larger maps keep bf16."""
    from autonav.search_space.blocks import SameConv2d

    torch.manual_seed(0)
    conv = SameConv2d(128, 128, 7, padding=3)
    small = torch.randn(8, 128, 2, 2)
    grads = []
    for _ in range(10):
        conv.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = conv(small)
        assert out.dtype == torch.float32
        out.square().mean().backward()
        grads.append(conv.weight.grad.clone())
    assert all(torch.isfinite(g).all() and torch.equal(g, grads[0]) for g in grads)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert conv(torch.randn(2, 128, 4, 4)).dtype == torch.bfloat16  # padding 3 < 4: bf16 as before
