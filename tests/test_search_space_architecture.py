"""Architecture JSON (round trip and every validation error), arch strings, and ``autonav export``."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import pytest
import torch

from autonav.cli import main
from autonav.errors import ArchitectureError
from autonav.search_space import (
    FORMAT_VERSION,
    Architecture,
    baseline_architecture,
    build_supernet,
    enumerate_architectures,
    load_architecture,
    sample_architectures,
    save_architecture,
)


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    """A valid file with β, written the way the search writes it."""
    net = build_supernet("L", in_channels=4, feature_dim=8, image_size=64)
    with torch.no_grad():
        for i, b in enumerate(net.arch_logits):
            b.copy_(torch.linspace(-1.0, 1.0, 9).roll(i))
    arch = net.architecture(provenance={"seed": 3})
    path = tmp_path / "arch.json"
    document = save_architecture(arch, path, feature_dim=8, provenance={"config": {"lr": 0.1}})
    return path, document


def test_json_round_trip_with_beta_and_provenance(saved: tuple[Path, dict[str, Any]]) -> None:
    path, document = saved
    data = json.loads(path.read_text())
    assert data == document and data["format_version"] == FORMAT_VERSION
    assert data["space"] == "L" and len(data["ops"]) == 7 and data["image_size"] == [64, 64]
    assert data["params"] == data["complexity"]["encoder"]["params"] > 0
    assert data["flops"] == 2 * data["macs"] and data["complexity"]["projection"]["macs"] == 128 * 2 * 2 * 8
    assert all(abs(sum(row["probs"]) - 1.0) < 1e-5 for row in data["beta"])
    assert data["provenance"]["seed"] == 3 and data["provenance"]["config"] == {"lr": 0.1}
    assert "git_commit" in data["provenance"] and "created" in data["provenance"]
    arch = load_architecture(path)
    assert arch.to_string() == data["arch_string"] and arch.ops == tuple(data["ops"])
    assert arch.beta == tuple(tuple(row["logits"]) for row in data["beta"])
    assert arch.indices == tuple(int(torch.argmax(torch.tensor(r["logits"]))) for r in data["beta"])  # AN-Eq. 14
    assert arch.provenance["seed"] == 3
    save_architecture(arch, path.with_name("again.json"))
    assert load_architecture(path.with_name("again.json")) == arch


def _edit(path: Path, **changes: Any) -> Path:
    data = json.loads(path.read_text())
    for key, value in changes.items():
        if value is _DELETE:
            del data[key]
        else:
            data[key] = value
    path.write_text(json.dumps(data))
    return path


_DELETE = object()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"ops": ["conv1x1", "conv9x9", "identity", "identity", "identity", "identity", "identity"]},
         r"ops\[1\]: unknown op 'conv9x9' \(known: basic3, conv1x1"),
        ({"ops": ["identity"] * 6}, "ops: space L has 7 searchable layers, got 6"),
        ({"ops": ["conv7x7"] * 7}, r"ops\[0\]: op 'conv7x7' is not a candidate of space L layer conv1"),
        ({"space": "S"}, "ops: space S has 4 searchable layers, got 7"),
        ({"space": "XL"}, "space: unknown search space 'XL' \\(known: L, R18, S\\)"),
        ({"format_version": 2}, "format_version: expected 1, got 2"),
        ({"format_version": _DELETE}, "format_version: expected 1, got None"),
        ({"in_channels": 0}, r"in_channels: expected an integer in \[1, 64\]"),
        ({"in_channels": "4"}, "in_channels: expected an integer"),
        ({"in_channels": True}, "in_channels: expected an integer"),
        ({"image_size": [64]}, r"image_size: expected an integer or \[height, width\]"),
        ({"image_size": 8}, r"image_size: sides must be in \[32, 512\]"),
        ({"ops": "conv3x3"}, "ops: expected a list of op names"),
        ({"ops": _DELETE}, "ops: required field is missing"),
        ({"beta": [{"logits": [0.0] * 9}] * 6}, "beta: expected 7 logit vectors"),
        ({"beta": [{"logits": [0.0] * 8}] * 7}, r"beta\[0\]: expected 9 finite numbers"),
        ({"beta": [1, 2]}, "beta: expected a list of"),
        ({"format": "timm"}, "format: expected 'autonav-architecture'"),
    ],
)
def test_loader_names_the_bad_field(saved: tuple[Path, dict[str, Any]], changes: dict[str, Any],
                                    message: str) -> None:
    path = _edit(saved[0], **changes)
    with pytest.raises(ArchitectureError, match=message) as info:
        load_architecture(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_loader_rejects_bad_json_and_never_unpickles(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"format_version": 1, "space": "S",')
    with pytest.raises(ArchitectureError, match=r"bad.json: not valid JSON \(line 1"):
        load_architecture(bad)
    pickled = tmp_path / "arch.pkl"
    pickled.write_bytes(pickle.dumps(baseline_architecture(4)))
    with pytest.raises(ArchitectureError, match="not valid JSON"):
        load_architecture(pickled)
    with pytest.raises(ArchitectureError, match="expected a JSON object, got list"):
        bad.write_text("[]")
        load_architecture(bad)
    with pytest.raises(ArchitectureError, match="cannot read architecture file"):
        load_architecture(tmp_path / "missing.json")


def test_arch_strings_round_trip_for_all_of_s_and_samples_of_l() -> None:
    strings = set()
    for indices in enumerate_architectures("S"):
        arch = Architecture.from_indices("S", indices, 4, 64)
        text = arch.to_string()
        strings.add(text)
        assert Architecture.from_string(text, 4, 64) == arch
    assert len(strings) == 625
    for indices in sample_architectures("L", 100, 0):
        arch = Architecture.from_indices("L", indices, 3, (64, 96))
        assert Architecture.from_string(str(arch), 3, (64, 96)).indices == indices
    full = Architecture.from_string("S:conv7x7-c3-conv3x3-c3", 4, 64)
    assert full == baseline_architecture(4, 64)
    with pytest.raises(ArchitectureError, match="expected '<space>:<op>-<op>-...'"):
        Architecture.from_string("c7-c3-c3-c3", 4, 64)
    with pytest.raises(ArchitectureError, match=r"ops\[0\]: op 'sepconv3x3_e3' is not a candidate of space S"):
        Architecture.from_string("S:s3e3-c3-c3-c3", 4, 64)


# ------------------------------------------------------------------------------------------------ CLI


def test_export_writes_checks_and_prints(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "arch.json"
    argv = ["export", "--space", "S", "--ops", "conv7x7,conv3x3,conv3x3,conv3x3", "--in-channels", "4",
            "--image-size", "64", "--out", str(out)]
    assert main(argv) == 0
    assert load_architecture(out) == baseline_architecture(4, 64)
    assert main(["export", "--check", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "ok: S:c7-c3-c3-c3" in printed and "MACs" in printed and "FLOPs" in printed
    base = tmp_path / "base.json"
    assert main(["export", "--baseline", "--in-channels", "3", "--image-size", "256", "--out", str(base)]) == 0
    assert json.loads(base.read_text())["complexity"]["encoder"]["macs_with_bias"] == 208_568_320
    assert "(208.57M)" in capsys.readouterr().out
    lfile = tmp_path / "l.json"
    assert main(["export", "--arch-string", "L:s3e6-id-c1-p3-s5e3-s7e6-id", "--image-size", "64", "80",
                 "--feature-dim", "32", "--out", str(lfile)]) == 0
    assert load_architecture(lfile).image_size == (64, 80)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--space", "S", "--ops", "conv7x7,foo,conv3x3,conv3x3"], "ops[1]: unknown op 'foo'"),
        (["--space", "L", "--ops", "conv3x3,conv3x3,conv3x3,conv3x3"], "ops: space L has 7 searchable layers"),
        (["--ops", "conv3x3"], "--space: required with --ops"),
        (["--baseline", "--in-channels", "0"], "in_channels: expected an integer"),
        (["--baseline", "--space", "L"], "--space: the baseline belongs to space S"),
        (["--arch-string", "Q:c1"], "space: unknown search space 'Q'"),
        (["--baseline", "--feature-dim", "0"], "feature_dim: expected a positive integer"),
    ],
)
def test_export_errors_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
                                            message: str) -> None:
    assert main(["export", *argv, "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("autonav export: error:")
    assert not (tmp_path / "x.json").exists()


def test_export_check_rejects_a_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format_version": 0}))
    assert main(["export", "--check", str(bad)]) == 2
    assert "format_version: expected 1, got 0" in capsys.readouterr().err
