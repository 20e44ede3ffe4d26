"""Stage 1 sampling and split rules of issue 25: FairNAS strict fairness and the few-shot supernet."""

from __future__ import annotations

import pytest
import torch

from autonav.auxiliary.trainer import train_auxiliary
from autonav.search_space.strategies import fair_paths
from autonav.search_space.supernet import MixedLayer, build_supernet
from test_auxiliary_train import SIZE, _config, _make_store


def test_fair_paths_draw_every_candidate_of_every_layer_exactly_once() -> None:
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        paths = fair_paths([5, 5, 5, 5], gen)
        assert len(paths) == 5
        for layer in range(4):
            assert sorted(p[layer] for p in paths) == [0, 1, 2, 3, 4]
    uneven = fair_paths([3, 5], gen)
    assert sorted(p[1] for p in uneven) == [0, 1, 2, 3, 4] and set(p[0] for p in uneven) == {0, 1, 2}


@pytest.mark.slow
def test_one_fair_step_moves_every_candidate_where_spos_moves_one(tmp_path) -> None:
    store = _make_store(tmp_path / "frames")
    torch.manual_seed(0)
    net = build_supernet("S", 4, 32, SIZE)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    train_auxiliary(net, _config(iterations=1, sampling="fair"), store, tmp_path / "run")
    for name, layer in net.named_modules():
        if isinstance(layer, MixedLayer):
            for i, cand in enumerate(layer.candidates):
                moved = any(not torch.equal(p, before[f"{name}.candidates.{i}.{pn}"])
                            for pn, p in cand.state_dict().items())
                params = sum(1 for _ in cand.parameters())
                assert moved or params == 0, f"{name}.candidates.{i} got no update in a fair step"


def test_each_few_shot_sub_supernet_trains_only_its_own_paths(tmp_path) -> None:
    from autonav.auxiliary import trainer

    store = _make_store(tmp_path / "frames")
    torch.manual_seed(0)
    net = build_supernet("S", 4, 32, SIZE, few_shot=True)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    drawn: list[list[int]] = []
    original = trainer.sample_path

    def recording(model, generator):
        path = original(model, generator)
        drawn.append(path)
        return path

    trainer.sample_path = recording
    try:
        train_auxiliary(net, _config(iterations=6), store, tmp_path / "run")
    finally:
        trainer.sample_path = original
    firsts = {p[0] for p in drawn}
    assert len(drawn) == 6 and len(firsts) >= 2
    for k, sub in enumerate(net.subnets):
        moved = [name for name, v in sub.state_dict().items() if not name.startswith("arch_logits")
                 if not torch.equal(v, before[f"subnets.{k}.{name}"])]
        if k not in firsts:
            assert moved == [], f"sub-supernet {k} trained on paths not its own: {moved[:3]}"
            continue
        assert moved, f"sub-supernet {k} never trained"
        # inside sub-supernet k, layer 0 only ever ran candidate k
        layer0 = [name for name in moved if name.startswith("layers.") and ".candidates." in name
                  and name.split(".")[1] == str(_first_mixed(sub))]
        assert all(name.split(".")[3] == str(k) for name in layer0), layer0


def _first_mixed(sub) -> int:
    return next(i for i, layer in enumerate(sub.layers) if isinstance(layer, MixedLayer))


def test_a_few_shot_supernet_routes_a_path_to_its_sub_supernet_and_round_trips() -> None:
    torch.manual_seed(0)
    net = build_supernet("S", 4, 32, SIZE, few_shot=True)
    x = torch.rand(2, 4, SIZE, SIZE)
    net.eval()
    arch = (2, 1, 4, 0)
    assert torch.equal(net(x, arch).feature, net.subnets[2](x, arch).feature)
    copy = build_supernet("S", 4, 32, SIZE, few_shot=True)
    copy.load_state_dict(net.state_dict())
    copy.eval()
    assert torch.equal(copy(x, arch).feature, net(x, arch).feature)
    from autonav.search_space import Architecture

    encoder = net.extract(Architecture.from_indices("S", arch, 4, SIZE))
    encoder.eval()
    assert torch.allclose(encoder(x).feature, net(x, arch).feature, atol=1e-5)
