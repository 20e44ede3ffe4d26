"""The cheaper dense decoders (bilinear finish) and the resume rules of the new Stage 1 settings."""

from __future__ import annotations

import pytest
import torch

from autonav.auxiliary.config import AuxiliaryConfig
from autonav.auxiliary.heads import DenseDecoder
from autonav.auxiliary.trainer import CHECKPOINT, train_auxiliary
from autonav.errors import CheckpointError
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from tests.test_auxiliary_train import TinyEncoder, _config, _make_store


def _upsamplings(decoder: DenseDecoder) -> int:
    return sum(isinstance(m, torch.nn.Upsample) for m in decoder.modules())


@pytest.mark.parametrize("levels", [0, 1, 2])
def test_bilinear_finish_keeps_the_output_size(levels):
    full = DenseDecoder(128, 3, (2, 2), (64, 64), width=32)
    cheap = DenseDecoder(128, 3, (2, 2), (64, 64), width=32, bilinear_levels=levels)
    x = torch.randn(2, 128, 2, 2)
    assert cheap(x).shape == full(x).shape == (2, 3, 64, 64)
    assert _upsamplings(cheap) == _upsamplings(full) - levels == 5 - levels


def test_more_levels_than_upsamplings_is_bilinear_only():
    decoder = DenseDecoder(16, 1, (8, 8), (32, 32), bilinear_levels=5)
    assert _upsamplings(decoder) == 0 and decoder(torch.randn(1, 16, 8, 8)).shape == (1, 1, 32, 32)


def test_config_checks():
    with pytest.raises(ValueError, match="decoder_bilinear_levels"):
        AuxiliaryConfig(decoder_bilinear_levels=-1)
    with pytest.raises(ValueError, match="precision"):
        AuxiliaryConfig(precision="fp16")


def test_checkpoint_from_before_the_new_keys_resumes_as_fp32_full_decoders(tmp_path):
    store = _make_store(tmp_path / "frames", shards=1)
    torch.manual_seed(0)
    train_auxiliary(TinyEncoder(), _config(iterations=2, checkpoint_every=1, precision="fp32"), store, tmp_path / "run")
    path = tmp_path / "run" / CHECKPOINT
    state = load_checkpoint(path)
    for key in ("precision", "decoder_bilinear_levels"):
        del state["config"][key]  # as written before these settings existed
    save_checkpoint(path, state)
    with pytest.raises(CheckpointError, match="config.precision was 'fp32'"):
        train_auxiliary(TinyEncoder(), _config(iterations=3, precision="bf16"), store, tmp_path / "run", resume=True)
    result = train_auxiliary(TinyEncoder(), _config(iterations=3, precision="fp32"), store, tmp_path / "run",
                             resume=True)
    assert result.iterations == 3 and result.precision == "fp32"
