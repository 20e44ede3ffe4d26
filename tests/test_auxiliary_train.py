"""Stage 1 trainer: losses go down, SPOS leaves unsampled ops alone, resume is bit-exact, eval + PNG work."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from autonav.auxiliary.config import AuxiliaryConfig
from autonav.auxiliary.evaluate import evaluate_auxiliary, training_mean_depth
from autonav.auxiliary.trainer import train_auxiliary
from autonav.data.synthetic import SIZE, synthetic_frames
from autonav.errors import CheckpointError
from autonav.search_space.encoder import EncoderOutput

_make_store = synthetic_frames  # the store tests/test_distributed.py and test_stage1_sampling.py import from here


class TinyEncoder(nn.Module):
    """A small standalone encoder with the EncoderOutput contract."""

    def __init__(self, dim: int = 32) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(4, 8, 3, 2, 1), nn.ReLU(), nn.Conv2d(8, 16, 3, 2, 1), nn.ReLU())
        self.proj = nn.Linear(16 * 8 * 8, dim)

    def forward(self, x: torch.Tensor) -> EncoderOutput:
        fmap = self.body(x)
        return EncoderOutput(fmap, self.proj(fmap.flatten(1)))


class TinySupernet(nn.Module):
    """Two searchable layers with two candidates each, the supernet calling convention (arch per forward)."""

    def __init__(self, dim: int = 32) -> None:
        super().__init__()
        self.layers = nn.ModuleList([
            nn.ModuleList([nn.Conv2d(4, 8, 3, 2, 1), nn.Conv2d(4, 8, 5, 2, 2)]),
            nn.ModuleList([nn.Conv2d(8, 16, 3, 2, 1), nn.Conv2d(8, 16, 1, 2, 0)]),
        ])
        self.proj = nn.Linear(16 * 8 * 8, dim)

    @property
    def num_choices(self) -> list[int]:
        return [2, 2]

    def forward(self, x: torch.Tensor, arch: list[int]) -> EncoderOutput:
        assert len(arch) == 2
        for layer, i in zip(self.layers, arch):
            x = torch.relu(layer[i](x))
        return EncoderOutput(x, self.proj(x.flatten(1)))


def _config(**kw) -> AuxiliaryConfig:
    base = dict(iterations=8, batch_size=8, checkpoint_every=4, log_every=1, progress=False, decoder_width=16,
                head_hidden=32, buffer_shards=2, lr=2e-3)
    base.update(kw)
    return AuxiliaryConfig(**base)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny models on a shared 2-core machine: one intra-op thread is faster and avoids contention."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return _make_store(tmp_path_factory.mktemp("frames"))


@pytest.mark.slow
def test_short_run_lowers_every_loss(tmp_path):
    small = _make_store(tmp_path / "frames", shards=1)  # 48 frames: a short run can fit every head
    torch.manual_seed(0)
    cfg = _config(iterations=100, head_hidden=128, color_jitter=0.1)
    result = train_auxiliary(TinyEncoder(), cfg, small, tmp_path)
    assert set(result.losses) == {"depth", "normals", "reconstruction", "egomotion", "prediction", "total"}
    first, last = result.history[:10], result.history[-10:]
    for name in result.losses:
        before = np.mean([h[name] for h in first])
        after = np.mean([h[name] for h in last])
        assert after < 0.95 * before, f"{name}: {before:.4f} -> {after:.4f}"
    assert result.encoder_path.is_file() and result.heads_path.is_file() and result.checkpoint.is_file()
    assert any((tmp_path / "tb").iterdir())


def test_disabled_heads_are_not_built(store, tmp_path):
    torch.manual_seed(0)
    cfg = _config(iterations=2, weights={"depth": 1.0, "egomotion": 0.5})
    result = train_auxiliary(TinyEncoder(), cfg, store, tmp_path)
    assert sorted(result.heads.decoders) == ["depth", "egomotion"]
    assert set(result.losses) == {"depth", "egomotion", "total"}


def _run(store, out, cfg, model_seed=0, resume=False, stop_at=None):
    torch.manual_seed(model_seed)
    model = TinySupernet()

    def stop(iteration, _losses):
        if iteration == stop_at:
            raise KeyboardInterrupt

    return model, train_auxiliary(model, cfg, store, out, resume=resume, callback=stop if stop_at else None)


def test_resume_is_bit_exact(store, tmp_path):
    cfg = _config(iterations=8, checkpoint_every=3, hflip=True, color_jitter=0.2, weight_decay=1e-4)
    _, full = _run(store, tmp_path / "full", cfg)
    with pytest.raises(KeyboardInterrupt):
        _run(store, tmp_path / "cut", cfg, stop_at=5)  # dies after step 5; the last checkpoint is at step 3
    assert torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)["iteration"] == 3
    torch.manual_seed(123)  # the resumed process starts from a different global RNG state and fresh weights
    _, resumed = _run(store, tmp_path / "cut", cfg, model_seed=99, resume=True)
    for a, b in ((full.model, resumed.model), (full.heads, resumed.heads)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            assert torch.equal(sa[k], sb[k]), k
    assert [h["total"] for h in full.history] == [h["total"] for h in resumed.history]
    # resuming a finished run is a no-op that returns the same weights
    _, again = _run(store, tmp_path / "cut", cfg, model_seed=7, resume=True)
    assert all(torch.equal(v, again.model.state_dict()[k]) for k, v in full.model.state_dict().items())
    # a changed setting is refused, naming it
    with pytest.raises(CheckpointError, match="config.lr"):
        _run(store, tmp_path / "cut", _config(iterations=8, checkpoint_every=3, hflip=True, color_jitter=0.2,
                                               weight_decay=1e-4, lr=1e-3), resume=True)


def test_spos_updates_only_the_sampled_path(store, tmp_path):
    from autonav.search_space.supernet import MixedLayer, build_supernet

    torch.manual_seed(0)
    net = build_supernet("S", 4, 32, SIZE)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    result = train_auxiliary(net, _config(iterations=1, weight_decay=0.01), store, tmp_path)
    changed_layers = 0
    for name, layer in net.named_modules():
        if not isinstance(layer, MixedLayer):
            continue
        changed = [i for i, cand in enumerate(layer.candidates)
                   if any(not torch.equal(p, before[f"{name}.candidates.{i}.{pn}"]) for pn, p in cand.state_dict().items())]
        assert len(changed) <= 1, f"{name}: candidates {changed} all moved after one SPOS step"
        changed_layers += len(changed)
    assert changed_layers >= 1
    for logits in net.arch_parameters():  # beta is not Stage 1's business
        assert torch.equal(logits, torch.zeros_like(logits))
    state = torch.load(result.checkpoint, weights_only=True)["optimizer"]["state"]
    n_params = sum(1 for _ in net.weight_parameters()) + sum(1 for _ in result.heads.parameters())
    assert 0 < len(state) < n_params  # Adam holds moments only for what was on the path


def test_evaluation_and_grid(store, tmp_path):
    torch.manual_seed(0)
    cfg = _config(iterations=6, eval_every=3, eval_frames=40, eval_paths=2, grid_frames=3)
    result = train_auxiliary(TinySupernet(), cfg, store, tmp_path, eval_data=store)
    assert [e["iteration"] for e in result.evaluations] == [3, 3, 6, 6]
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert len(metrics) == 4 and metrics[0]["arch"] != metrics[1]["arch"]
    for m in metrics:
        assert m["frames"] == 40 and 0 <= m["egomotion_acc"] <= 1 and 0 <= m["normals_deg"] <= 180
        assert m["depth_l1_m"] > 0 and m["depth_l1_const_m"] > 0
    grid = cv2.imread(str(tmp_path / "eval" / "grid_0000006_0.png"))
    assert grid is not None and grid.shape[0] > 3 * SIZE and grid.shape[1] > 6 * SIZE
    # the constant predictor's error equals a direct computation over the same frames
    mean = training_mean_depth(store)
    direct = evaluate_auxiliary(result.model, result.heads, store, mean_depth=mean, arch=[0, 0], max_frames=None)
    depth = np.concatenate([store.load_shard(i)["depth"].astype(np.float32) for i in range(store.num_shards)])
    assert direct["depth_l1_const_m"] == pytest.approx(np.abs(depth - mean).mean(), rel=1e-4)
    assert direct["frames"] == store.num_frames
