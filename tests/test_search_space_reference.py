"""The ResNet-18-style reference encoder (space R18, op basic3): strings, JSON, shapes, counts, export."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from torch import nn

from autonav.cli import main
from autonav.errors import ArchitectureError
from autonav.search_space import (
    R18_WIDTHS,
    Architecture,
    architecture_to_dict,
    baseline_architecture,
    build_encoder,
    build_op,
    build_supernet,
    count_architectures,
    get_space,
    load_architecture,
    reference_architecture,
    resnet18_architecture,
    save_architecture,
)
from autonav.search_space.blocks import BasicBlock
from autonav.search_space.ops import LayerSpec

R18_STRING = "R18:" + "-".join(["b3"] * 8)


def test_r18_is_one_architecture_whose_string_round_trips() -> None:
    space = get_space("R18")
    assert [slot.name for slot in space.slots][:2] == ["stem", "pool"] and space.num_choices == [1] * 8
    assert count_architectures(space) == 1 and not any(slot.searchable for slot in space.slots)
    arch = reference_architecture("resnet18", 4, 64)
    assert arch == resnet18_architecture(4, 64) and arch.to_string() == R18_STRING
    assert Architecture.from_string(R18_STRING, 4, 64) == arch
    assert Architecture.from_string("R18:" + "-".join(["basic3"] * 8), 4, 64) == arch  # full names too
    with pytest.raises(ArchitectureError, match=r"ops\[0\]: op 'conv3x3' is not a candidate of space R18"):
        Architecture.from_string("R18:c3" + "-b3" * 7, 4, 64)
    with pytest.raises(ArchitectureError, match="space R18 has 8 searchable layers, got 4"):
        Architecture.from_string("R18:b3-b3-b3-b3", 4, 64)


def test_reference_names() -> None:
    assert reference_architecture("splitnet", 3, 64) == baseline_architecture(3, 64)
    with pytest.raises(ArchitectureError, match=r"unknown reference architecture 'resnet50' \(known: resnet18, "):
        reference_architecture("resnet50", 4, 64)


def test_json_round_trip(tmp_path: Path) -> None:
    arch = resnet18_architecture(4, 64)
    document = save_architecture(arch, tmp_path / "r18.json", feature_dim=256)
    assert load_architecture(tmp_path / "r18.json") == arch
    assert json.loads((tmp_path / "r18.json").read_text()) == document
    assert document["arch_string"] == R18_STRING and len(document["layers"]) == 10
    assert [layer["output_size"] for layer in document["layers"]][1::2] == [[16, 16], [16, 16], [8, 8], [4, 4], [2, 2]]


def test_encoder_feature_on_rgbd_64_and_gradients() -> None:
    torch.manual_seed(0)
    encoder = build_encoder(resnet18_architecture(4, 64), feature_dim=256)
    out = encoder(torch.rand(2, 4, 64, 64))
    assert out.feature.shape == (2, 256) and out.feature_map.shape == (2, R18_WIDTHS[-1], 2, 2)
    out.feature.sum().backward()
    assert all(p.grad is not None for p in encoder.parameters())


def test_projection_shortcut_exactly_where_stride_or_channels_change() -> None:
    space = get_space("R18")
    encoder = build_encoder(resnet18_architecture(4, 64), feature_dim=8)
    blocks = [(slot, m) for slot, m in zip(space.slots, encoder.features) if isinstance(m, BasicBlock)]
    assert len(blocks) == 8
    projected = [slot.name for slot, m in blocks if not isinstance(m.shortcut, nn.Identity)]
    assert projected == ["res2a", "res3a", "res4a"]
    # The op works for any layer spec the slot gives, e.g. a stride-4 stem or a channel change alone.
    for spec, side in ((LayerSpec(4, 32, 4), 5), (LayerSpec(16, 32, 1), 17), (LayerSpec(32, 32, 1), 17)):
        op = build_op("b3", spec)
        assert op(torch.zeros(1, spec.in_channels, 17, 17)).shape == (1, 32, side, side)  # ceil(17 / stride)
        assert isinstance(op.shortcut, nn.Identity) == (spec.stride == 1 and spec.in_channels == spec.out_channels)


def test_counts_exceed_the_baseline() -> None:
    r18 = architecture_to_dict(resnet18_architecture(4, 64), feature_dim=256)
    base = architecture_to_dict(baseline_architecture(4, 64), feature_dim=256)
    # By hand: conv weights 36,864 + 131,072 + 524,288 + 2,097,152 per stage, stem 4*32*49 + 32, GroupNorm 4,800.
    assert r18["params"] == 2_800_480 > base["params"] > 0
    # By hand: stem 32*32*32*4*49 = 6,422,528, stage 1 9,437,184, stages 2-4 8,388,608 each (shortcuts included).
    assert r18["macs"] == 41_025_536 > base["macs"] > 0 and r18["flops"] == 2 * r18["macs"]
    assert r18["complexity"]["projection"]["params"] == 256 * 2 * 2 * 256 + 256


def test_supernet_refuses_a_fixed_space() -> None:
    with pytest.raises(ArchitectureError, match="R18 holds a single architecture"):
        build_supernet("R18", in_channels=4, feature_dim=8, image_size=64)


def test_export_reference(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r18.json"
    argv = ["export", "--reference", "resnet18", "--in-channels", "4", "--image-size", "64", "--feature-dim", "256",
            "--out", str(out)]
    assert main(argv) == 0
    assert load_architecture(out) == resnet18_architecture(4, 64)
    assert json.loads(out.read_text())["complexity"]["feature_dim"] == 256
    assert f"wrote {out}: {R18_STRING}" in capsys.readouterr().out
    for bad, message in ((["--reference", "resnet50"], "unknown reference architecture 'resnet50'"),
                         (["--reference", "resnet18", "--space", "S"], "--space: reference 'resnet18' belongs")):
        assert main(["export", *bad, "--out", str(tmp_path / "x.json")]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1 and err.startswith("autonav export: error:")
    assert not (tmp_path / "x.json").exists()
