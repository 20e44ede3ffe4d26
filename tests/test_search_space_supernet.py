"""Supernet: explicit single paths, the four sampling strategies, parameter groups, weight inheritance,
and no optimiser drift on unsampled ops."""

from __future__ import annotations

import pytest
import torch

from autonav.errors import ArchitectureError
from autonav.search_space import (
    Architecture,
    FixedPath,
    FullMixture,
    MixedLayer,
    PathChoice,
    ProxylessBinaryGate,
    Supernet,
    TwoPath,
    UniformPath,
    build_encoder,
    build_supernet,
    sample_architectures,
)

IMAGE = 64


@pytest.fixture(scope="module")
def net_s() -> Supernet:
    torch.manual_seed(0)
    return build_supernet("S", in_channels=4, feature_dim=16, image_size=IMAGE)


@pytest.fixture(scope="module")
def net_l() -> Supernet:
    torch.manual_seed(1)
    return build_supernet("L", in_channels=4, feature_dim=16, image_size=IMAGE)


def _x(batch: int = 2, seed: int = 0) -> torch.Tensor:
    return torch.randn(batch, 4, IMAGE, IMAGE, generator=torch.Generator().manual_seed(seed))


def _grads_of(layer: MixedLayer) -> list[bool]:
    """Per candidate: did any parameter receive a gradient?"""
    return [any(p.grad is not None for p in c.parameters()) for c in layer.candidates]


def _mixed(net: Supernet) -> list[MixedLayer]:
    return [m for m in net.layers if isinstance(m, MixedLayer)]


def test_forward_checks_architecture_and_input(net_s: Supernet) -> None:
    x = _x()
    out = net_s(x, [4, 2, 2, 2])
    assert out.feature_map.shape == (2, 128, 2, 2) and out.feature.shape == (2, 16)
    with pytest.raises(ArchitectureError, match="needs 4 op indices, got 3"):
        net_s(x, [0, 0, 0])
    with pytest.raises(ArchitectureError, match=r"architecture\[1\]: op index 5 not in \[0, 5\)"):
        net_s(x, [0, 5, 0, 0])
    with pytest.raises(ValueError, match="built for input"):
        net_s(torch.zeros(2, 4, 32, 32), [0, 0, 0, 0])


def test_parameter_groups_are_disjoint_and_freezable(net_s: Supernet) -> None:
    arch, weights = net_s.arch_parameters(), net_s.weight_parameters()
    assert [tuple(b.shape) for b in arch] == [(5,)] * 4
    assert {id(p) for p in arch}.isdisjoint(id(p) for p in weights)
    assert len(arch) + len(weights) == len(list(net_s.parameters()))
    net_s.zero_grad(set_to_none=True)
    net_s.set_weights_trainable(False)
    try:
        TwoPath(seed=0)(net_s, _x()).feature.sum().backward()
        assert all(p.grad is None for p in net_s.weight_parameters())
        assert all(b.grad is not None for b in arch)
    finally:
        net_s.set_weights_trainable(True)
        net_s.zero_grad(set_to_none=True)
    net_s.set_arch_trainable(False)
    try:
        FullMixture()(net_s, _x()).feature.sum().backward()
        assert all(b.grad is None for b in arch)
    finally:
        net_s.set_arch_trainable(True)
        net_s.zero_grad(set_to_none=True)


def test_mode1_fixed_path_is_the_explicit_single_path(net_l: Supernet) -> None:
    arch = (3, 1, 0, 8, 2, 5, 1)
    strategy = FixedPath(arch)
    assert [c.indices for c in strategy.sample(net_l)] == [(i,) for i in arch]
    assert torch.equal(strategy(net_l, _x()).feature, net_l(_x(), arch).feature)


def test_mode2_uniform_is_seeded_uniform_and_trains_only_the_sampled_ops(net_l: Supernet) -> None:
    draws = [tuple(c.indices[0] for c in UniformPath(seed=3).sample(net_l)) for _ in range(2)]
    assert draws[0] == draws[1]  # same seed, same first draw
    strategy = UniformPath(seed=3)
    many = [tuple(c.indices[0] for c in strategy.sample(net_l)) for _ in range(400)]
    assert many[0] == draws[0]
    counts = torch.bincount(torch.tensor(many).flatten(), minlength=9)
    assert counts.min() > 0.6 * 400 * 7 / 9  # every op drawn roughly 1/9 of the time

    net_l.zero_grad(set_to_none=True)
    out = strategy(net_l, _x())
    out.feature.sum().backward()
    for layer, choice in zip(_mixed(net_l), strategy.last_paths):
        assert _grads_of(layer) == [i in choice.indices and len(list(c.parameters())) > 0
                                    for i, c in enumerate(layer.candidates)]
    assert all(b.grad is None for b in net_l.arch_parameters())  # single path never touches β
    net_l.zero_grad(set_to_none=True)


def test_mode3_two_path_weights_and_gradient_reach_exactly_the_two_drawn_logits(net_l: Supernet) -> None:
    with torch.no_grad():
        for b in net_l.arch_logits:
            b.copy_(torch.randn(9, generator=torch.Generator().manual_seed(5)))
    try:
        strategy = TwoPath(seed=11)
        paths = strategy.sample(net_l)
        for choice, logits in zip(paths, net_l.arch_logits):
            assert len(set(choice.indices)) == 2
            assert torch.allclose(choice.weights, torch.softmax(logits[list(choice.indices)], 0))  # AN-Eq. 11, N=2
        # A layer's output is the softmax-weighted sum of the two drawn candidates.
        layer, choice = _mixed(net_l)[0], paths[0]
        x = _x()
        manual = sum(w * layer.candidates[i](x) for w, i in zip(choice.weights, choice.indices))
        assert torch.allclose(layer(x, choice), manual, atol=1e-6)

        net_l.zero_grad(set_to_none=True)
        net_l.forward_paths(x, paths).feature.pow(2).mean().backward()
        for logits, choice, layer in zip(net_l.arch_logits, paths, _mixed(net_l)):
            nonzero = set(torch.nonzero(logits.grad).flatten().tolist())
            assert nonzero == set(choice.indices)
            assert [g for i, g in enumerate(_grads_of(layer)) if i not in choice.indices] == [False] * 7
    finally:
        with torch.no_grad():
            for b in net_l.arch_logits:
                b.zero_()
        net_l.zero_grad(set_to_none=True)


def test_mode3_draws_follow_softmax_beta(net_s: Supernet) -> None:
    with torch.no_grad():
        for b in net_s.arch_logits:
            b.copy_(torch.tensor([8.0, -8.0, 8.0, -8.0, -8.0]))
    try:
        strategy = TwoPath(seed=0)
        drawn = {frozenset(c.indices) for _ in range(50) for c in strategy.sample(net_s)}
        assert drawn == {frozenset({0, 2})}
    finally:
        with torch.no_grad():
            for b in net_s.arch_logits:
                b.zero_()


def test_mode4_full_mixture_is_the_softmax_sum_of_all_candidates(net_s: Supernet) -> None:
    with torch.no_grad():
        net_s.arch_logits[0].copy_(torch.tensor([0.5, -1.0, 2.0, 0.0, 1.0]))
    try:
        x = _x()
        paths = FullMixture().sample(net_s)
        layer = _mixed(net_s)[0]
        probs = torch.softmax(net_s.arch_logits[0], 0)
        manual = sum(p * c(x) for p, c in zip(probs, layer.candidates))
        assert torch.allclose(layer(x, paths[0]), manual, atol=1e-6)
        net_s.zero_grad(set_to_none=True)
        net_s.forward_paths(x, paths).feature.pow(2).mean().backward()
        assert all(bool((b.grad != 0).all()) for b in net_s.arch_logits)
        assert all(all(_grads_of(layer)[i] for i in (0, 2, 3, 4)) for layer in _mixed(net_s))  # 1 = pool, no params
    finally:
        with torch.no_grad():
            net_s.arch_logits[0].zero_()
        net_s.zero_grad(set_to_none=True)


def test_proxyless_gate_forwards_one_path_but_grads_two_logits(net_s: Supernet) -> None:
    strategy = ProxylessBinaryGate(seed=2)
    paths = strategy.sample(net_s)
    x = _x()
    active = [c.indices[int(torch.argmax(c.weights.detach()))] for c in paths]
    assert all(sorted(c.weights.detach().tolist()) == [0.0, 1.0] for c in paths)
    out = net_s.forward_paths(x, paths)
    assert torch.allclose(out.feature, net_s(x, active).feature, atol=1e-6)
    net_s.zero_grad(set_to_none=True)
    out.feature.pow(2).mean().backward()
    for logits, choice in zip(net_s.arch_logits, paths):
        assert set(torch.nonzero(logits.grad).flatten().tolist()) == set(choice.indices)
    net_s.zero_grad(set_to_none=True)


def test_path_choice_validates_weights() -> None:
    with pytest.raises(ValueError, match="need weights"):
        PathChoice((0, 1))
    with pytest.raises(ValueError, match="for 2 paths"):
        PathChoice((0, 1), torch.ones(3))


@pytest.mark.parametrize("optimizer_name", ["adam_l2", "adamw"])
def test_unsampled_ops_get_no_optimiser_step(optimizer_name: str) -> None:
    """Params and Adam state of an op off the path stay exactly as they were, weight decay included."""
    torch.manual_seed(0)
    net = build_supernet("S", in_channels=4, feature_dim=8, image_size=IMAGE)
    params = net.weight_parameters()
    opt = (torch.optim.Adam(params, lr=1e-2, weight_decay=0.1) if optimizer_name == "adam_l2"
           else torch.optim.AdamW(params, lr=1e-2, weight_decay=0.1))
    layer0 = _mixed(net)[0]
    never, earlier = layer0.candidates[0], layer0.candidates[3]  # conv1x1 never sampled, conv5x5 only at step 0

    def step(arch: tuple[int, ...]) -> None:
        opt.zero_grad(set_to_none=True)
        net(_x(), arch).feature.pow(2).mean().backward()
        opt.step()

    never_before = [p.detach().clone() for p in never.parameters()]
    step((3, 2, 2, 2))
    earlier_after = [p.detach().clone() for p in earlier.parameters()]
    earlier_state = [{k: v.clone() for k, v in opt.state[p].items()} for p in earlier.parameters()]
    assert all(s and int(s["step"]) == 1 for s in earlier_state)
    for _ in range(3):
        step((4, 2, 2, 2))
    for p, before in zip(never.parameters(), never_before):
        assert torch.equal(p, before) and p not in opt.state
    for p, before, state in zip(earlier.parameters(), earlier_after, earlier_state):
        assert torch.equal(p, before)
        assert all(torch.equal(opt.state[p][k], v) for k, v in state.items())
    used = layer0.candidates[4]
    assert all(int(opt.state[p]["step"]) == 3 for p in used.parameters())


@pytest.mark.parametrize("space", ["S", "L"])
def test_standalone_encoder_with_inherited_weights_matches_single_path(space: str, net_s: Supernet,
                                                                       net_l: Supernet) -> None:
    net = net_s if space == "S" else net_l
    x = _x(seed=4)
    for indices in sample_architectures(space, 3, 0):
        arch = net.architecture(indices)
        encoder = net.extract(arch)
        with torch.no_grad():
            mine, theirs = encoder(x), net(x, indices)
        # The standalone encoder runs channels-last kernels: the same function up to summation order.
        assert torch.allclose(mine.feature_map, theirs.feature_map, rtol=1e-5, atol=1e-5)
        assert torch.allclose(mine.feature, theirs.feature, rtol=1e-5, atol=1e-5)
        assert sum(p.numel() for p in encoder.parameters()) < sum(p.numel() for p in net.weight_parameters())
    fresh = build_encoder(arch, feature_dim=16)
    with torch.no_grad():
        assert not torch.allclose(fresh(x).feature, net(x, indices).feature)
    with pytest.raises(ArchitectureError, match="image_size: architecture has"):
        net.extract(Architecture(space, arch.ops, 4, 96))


def test_derive_is_argmax_beta_and_carries_beta(net_s: Supernet) -> None:
    with torch.no_grad():
        for layer, b in enumerate(net_s.arch_logits):
            b.copy_(torch.nn.functional.one_hot(torch.tensor(layer % 5), 5).float())
    try:
        assert net_s.derive() == (0, 1, 2, 3)  # AN-Eq. 14
        arch = net_s.architecture()
        assert arch.to_string() == "S:c1-p3-c3-c5" and arch.beta[1] == (0.0, 1.0, 0.0, 0.0, 0.0)
    finally:
        with torch.no_grad():
            for b in net_s.arch_logits:
                b.zero_()


def test_reassociated_mixture_equals_plain_weighted_sum_in_value_and_beta_gradient(net_l: Supernet) -> None:
    """MixedLayer's memory-saving form g_r + Σ w_k (g_k - g_r) is AN-Eq. 11 exactly, gradients included."""
    layer, x = _mixed(net_l)[1], torch.randn(2, 32, 16, 16, generator=torch.Generator().manual_seed(2))
    logits = torch.randn(9, generator=torch.Generator().manual_seed(3)).requires_grad_(True)
    target = torch.randn(2, 64, 16, 16, generator=torch.Generator().manual_seed(4))
    results = []
    for normalized in (True, False):
        for indices in ((4, 7), tuple(range(9))):
            weights = torch.softmax(logits[list(indices)], 0)
            out = layer(x, PathChoice(indices, weights, normalized=normalized))
            (grad,) = torch.autograd.grad((out - target).pow(2).mean(), logits)
            results.append((out.detach(), grad))
    for (out_a, grad_a), (out_b, grad_b) in zip(results[:2], results[2:]):
        assert torch.allclose(out_a, out_b, atol=1e-5) and torch.allclose(grad_a, grad_b, atol=1e-6)
        assert grad_a.abs().sum() > 0
    unnormalized = PathChoice((0, 2), torch.tensor([0.3, 2.0]), normalized=False)
    manual = 0.3 * layer.candidates[0](x) + 2.0 * layer.candidates[2](x)
    assert torch.allclose(layer(x, unnormalized), manual, atol=1e-5)
