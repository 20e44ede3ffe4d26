"""Localisation network: losses by hand, panorama shuffle, symmetric F_Loc, triplet rules, train + exact resume."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from stand_ins import TinyEncoder

from autonav.config import from_dict
from autonav.data.shards import FrameShards
from autonav.errors import CheckpointError, ConfigError
from autonav.sim.agent import wrap_angle
from autonav.sim.simulator import SimConfig, Simulator
from autonav.topological.localization import (
    LocalizationNet,
    classification_loss,
    info_nce_loss,
    panorama_shuffle,
    triplet_loss,
)
from autonav.topological.loc_train import (
    LocalizationConfig,
    evaluate_localization,
    load_localization,
    roc_auc,
    step_losses,
    train_localization,
    triplet_images,
)
from autonav.topological.pairs import PairConfig, collect_triplets, line_of_sight, plan_shards

SIM = SimConfig(width=16, height=16)
PAIRS = PairConfig(scenes=2, triplets=10, split="train", workers=1, triplets_per_shard=3, seed=5)


def _net(seed: int = 0, embed_dim: int = 6) -> LocalizationNet:
    torch.manual_seed(seed)
    return LocalizationNet(TinyEncoder(4, 8), feature_dim=8, embed_dim=embed_dim, hidden_dim=12)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return collect_triplets(PAIRS, SIM, tmp_path_factory.mktemp("loc") / "train", progress=False)


# -- losses ----------------------------------------------------------------------------------------------
def test_triplet_loss_by_hand():
    a = torch.zeros(2, 2)
    p = torch.tensor([[1.0, 0.0], [0.0, 1.0]])  # d(a, p) = 1
    far = torch.tensor([[3.0, 0.0], [0.0, -3.0]])  # d(a, n) = 3: margin satisfied
    assert triplet_loss(a, p, far, margin=0.5).item() == 0.0
    near = torch.tensor([[1.2, 0.0], [0.0, 0.0]])  # 0.5 + 1 - 1.2 = 0.3 and 0.5 + 1 - 0 = 1.5
    assert triplet_loss(a, p, near, margin=0.5).item() == pytest.approx((0.3 + 1.5) / 2)


def test_classification_loss_is_bce():
    net = _net()
    with torch.no_grad():
        for layer in (net.head[0], net.head[2]):
            layer.weight.zero_()
        net.head[2].bias.fill_(0.0)
    e = torch.nn.functional.normalize(torch.randn(3, 6), dim=-1)
    # logits 0 everywhere: -log(1/2) - log(1/2)
    assert classification_loss(net, e, e, e).item() == pytest.approx(2 * math.log(2), rel=1e-6)
    net = _net(1)
    a, p, n = (torch.nn.functional.normalize(torch.randn(4, 6), dim=-1) for _ in range(3))
    lp, ln = net.pair_logits(a, p), net.pair_logits(a, n)
    expected = (-torch.log(torch.sigmoid(lp)) - torch.log(1 - torch.sigmoid(ln))).mean()
    assert classification_loss(net, a, p, n).item() == pytest.approx(expected.item(), rel=1e-5)


def test_info_nce_by_hand_and_ordering():
    e = torch.eye(2)
    # logits [[1, 0], [0, 1]] at tau = 1: -log(e / (e + 1)) per row
    assert info_nce_loss(e, e, temperature=1.0).item() == pytest.approx(math.log(1 + math.exp(-1)), rel=1e-6)
    g = torch.Generator().manual_seed(0)
    x = torch.nn.functional.normalize(torch.randn(8, 16, generator=g), dim=-1)
    assert info_nce_loss(x, x, 0.1) < info_nce_loss(x, x[torch.roll(torch.arange(8), 1)], 0.1)
    with pytest.raises(ValueError, match="temperature"):
        info_nce_loss(x, x, 0.0)


def test_panorama_shuffle_rotates_whole_strips():
    b, w, patches = 6, 12, 4
    images = torch.arange(w, dtype=torch.float32).expand(b, 2, 3, w).clone()
    out = panorama_shuffle(images, patches, torch.Generator().manual_seed(0))
    assert out.shape == images.shape
    for i in range(b):
        shift = int(out[i, 0, 0, 0])
        assert shift % (w // patches) == 0 and shift != 0  # starts at a strip boundary, never the identity
        assert torch.equal(out[i], torch.roll(images[i], -shift, dims=-1))  # a rotation of the strip order
    again = panorama_shuffle(images, patches, torch.Generator().manual_seed(0))
    assert torch.equal(out, again)
    assert torch.equal(panorama_shuffle(images, 1), images)
    with pytest.raises(ValueError, match="divisible"):
        panorama_shuffle(torch.zeros(1, 4, 8, 10), patches=4)


# -- network ---------------------------------------------------------------------------------------------
def test_pair_logits_symmetric_and_similarity():
    net = _net()
    images = torch.rand(5, 4, 16, 16)
    e = net.embed(images)
    assert e.shape == (5, 6)
    torch.testing.assert_close(e.norm(dim=-1), torch.ones(5))
    a, b = e[:3], e[2:]
    assert torch.equal(net.pair_logits(a, b), net.pair_logits(b, a))
    nodes = torch.nn.functional.normalize(torch.randn(2, 7, 6), dim=-1)
    cur = e[:2]
    sim = net.similarity(nodes, cur)
    assert sim.shape == (2, 7) and (sim > 0).all() and (sim < 1).all()
    torch.testing.assert_close(sim[1, 3], torch.sigmoid(net.pair_logits(nodes[1, 3], cur[1])))
    assert net.similarity(torch.zeros(2, 0, 6), cur).shape == (2, 0)
    with pytest.raises(ValueError, match="similarity"):
        net.similarity(nodes, e[:3])


# -- triplets --------------------------------------------------------------------------------------------
def test_pair_config_validation():
    with pytest.raises(ValueError, match="negative_distance"):
        PairConfig(positive_distance=2.0, negative_distance=1.5)
    with pytest.raises(ValueError, match="split"):
        PairConfig(split="dev")
    with pytest.raises(ConfigError, match="triplets"):
        from_dict(PairConfig, {"scenes": 4, "triplets": 2})
    plan = plan_shards(PairConfig(scenes=3, triplets=10, triplets_per_shard=2))
    assert [s for s, _ in plan] == [0, 0, 1, 1, 2, 2] and [n for _, n in plan] == [2, 2, 2, 1, 2, 1]


def test_triplets_follow_the_rules(store):
    assert store.num_frames == 10 and store.image_size == (16, 16)
    sims = {s: Simulator(s, SIM) for s in (0, 1)}  # geometry only: no renderer is started
    seen = set()
    for j in range(store.num_shards):
        d = store.load_shard(j)
        for role in ("anchor", "positive", "negative"):
            assert d[f"{role}_rgb"].shape[1:] == (16, 16, 3) and d[f"{role}_rgb"].dtype == np.uint8
            depth = d[f"{role}_depth"].astype(np.float32)
            assert depth.shape[1:] == (16, 16) and depth.min() >= 0 and depth.max() <= 1
        assert (d["positive_geodesic"] <= PAIRS.positive_distance).all()
        assert (d["negative_geodesic"] > PAIRS.negative_distance).all()
        for k in range(len(d["scene_seed"])):
            sim = sims[int(d["scene_seed"][k])]
            seen.add(int(d["scene_seed"][k]))
            a, p, n = d["anchor_pose"][k], d["positive_pose"][k], d["negative_pose"][k]
            assert sim.geodesic_distance(tuple(p[:2]), tuple(a[:2])) <= PAIRS.positive_distance + 1e-4
            assert sim.geodesic_distance(tuple(n[:2]), tuple(a[:2])) > PAIRS.negative_distance - 1e-4
            assert abs(wrap_angle(float(p[2] - a[2]))) <= math.radians(PAIRS.positive_yaw) + 1e-5
            assert line_of_sight(sim.grid, tuple(map(float, a[:2])), tuple(map(float, p[:2])))
    assert seen == {0, 1}


def test_collection_resumes_by_shard(store, tmp_path):
    partial = tmp_path / "partial"
    partial.mkdir()
    for f in store.root.iterdir():
        (partial / f.name).write_bytes(f.read_bytes())
    (partial / "shard_00001.npz").unlink()
    index = json.loads((partial / "index.json").read_text())
    index["complete"] = False
    (partial / "index.json").write_text(json.dumps(index))
    kept = (partial / "shard_00000.npz").stat().st_mtime_ns
    again = collect_triplets(PAIRS, SIM, partial, resume=True, progress=False)
    assert (partial / "shard_00000.npz").stat().st_mtime_ns == kept
    assert again.index["shards"] == store.index["shards"]
    for k, v in store.load_shard(1).items():
        np.testing.assert_array_equal(v, again.load_shard(1)[k])
    with pytest.raises(ConfigError, match="other settings"):
        collect_triplets(PairConfig(scenes=2, triplets=10, workers=1, triplets_per_shard=3, seed=6), SIM, partial,
                         resume=True, progress=False)


# -- training --------------------------------------------------------------------------------------------
def _cfg(**kw) -> LocalizationConfig:
    base = {"iterations": 6, "batch_size": 4, "embed_dim": 6, "checkpoint_every": 2, "log_every": 2,
            "buffer_shards": 2, "seed": 1}
    return LocalizationConfig(**{**base, **kw})


def test_train_writes_outputs_and_resumes_exactly(store, tmp_path):
    class Writer:
        def __init__(self):
            self.tags = set()

        def add_scalar(self, tag, value, step):
            self.tags.add(tag)

    writer = Writer()
    full_net = _net(0)
    full = train_localization(full_net, store, _cfg(), tmp_path / "full", writer=writer, progress=False)
    assert (tmp_path / "full" / "checkpoint.pt").is_file() and (tmp_path / "full" / "localization.pt").is_file()
    assert {"loc/triplet", "loc/classify", "loc/total"} <= writer.tags
    assert [h["iteration"] for h in full["history"]] == [2, 4, 6]

    def stop(iteration, _losses):
        if iteration == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_localization(_net(0), store, _cfg(), tmp_path / "cut", progress=False, callback=stop)
    assert torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)["iteration"] == 4
    torch.manual_seed(123)
    resumed_net = _net(99)  # other initial weights: everything must come from the checkpoint
    resumed = train_localization(resumed_net, store, _cfg(), tmp_path / "cut", resume=True, progress=False)
    for k, v in full_net.state_dict().items():
        assert torch.equal(v, resumed_net.state_dict()[k]), k
    assert full["history"] == resumed["history"]
    with pytest.raises(CheckpointError, match="config.lr"):
        train_localization(_net(0), store, _cfg(lr=1e-3), tmp_path / "cut", resume=True, progress=False)
    loaded = load_localization(_net(7), tmp_path / "full" / "localization.pt")
    for k, v in full_net.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k


def test_infonce_keeps_labels_out_of_the_encoder(store, tmp_path):
    net = _net(0)
    cfg = _cfg(loss="infonce", patches=4, iterations=2)
    batch = store.stream(4, 0, fields=[f"{r}_{k}" for r in ("anchor", "positive", "negative")
                                       for k in ("rgb", "depth")]).next_batch()
    losses = step_losses(net, triplet_images(batch), cfg, torch.Generator().manual_seed(0))
    assert set(losses) == {"infonce", "classify"}
    losses["classify"].backward()
    assert all(p.grad is None for p in net.encoder.parameters())
    assert all(p.grad is None for p in net.projection.parameters())
    assert net.head[0].weight.grad is not None
    out = train_localization(_net(0), store, cfg, tmp_path / "nce", progress=False)
    assert set(out["losses"]) == {"infonce", "classify", "total"}
    with pytest.raises(ConfigError, match="patches"):
        train_localization(_net(0), store, _cfg(loss="infonce", patches=5), tmp_path / "bad", progress=False)


def test_evaluate_localization(store):
    metrics = evaluate_localization(_net(0), store, batch_size=4)
    assert metrics["triplets"] == 10
    for key in ("accuracy", "positive_accuracy", "negative_accuracy", "auc", "mean_positive_prob",
                "mean_negative_prob", "triplet_accuracy"):
        assert 0.0 <= metrics[key] <= 1.0, key
    assert roc_auc(np.array([0.9, 0.4]), np.array([0.1, 0.4])) == pytest.approx(3.5 / 4)
    with pytest.raises(ConfigError, match="triplet store"):
        evaluate_localization(_net(0), _FakeStore(store))


class _FakeStore:
    """A store without the triplet fields."""

    def __init__(self, real: FrameShards):
        self.root = real.root
        self.fields = {"rgb": {}}
        self.image_size = real.image_size
