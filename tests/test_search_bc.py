"""Stage 2 (Algorithm 1) on synthetic demonstrations: split, alternation, derivation, resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from autonav.errors import EpisodeError
from autonav.policy.bc import Demonstration
from autonav.policy.demos import DemoSet, split_demonstrations
from autonav.search.bc_search import BCSearch, MaskedAdam, bc_validation_loss
from autonav.search.config import BCSearchConfig
from autonav.search_space import build_supernet

SIZE = 32


def synthetic_demos(num: int, seed: int = 0, scenes: int = 4) -> DemoSet:
    """Episodes whose expert label is a function of the image, so BC has something to learn."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(num):
        length = int(rng.integers(5, 20))
        obs = rng.random((length, SIZE, SIZE, 4)).astype(np.float16)
        action = (obs[:, :, :, 0].mean(axis=(1, 2)) > 0.5).astype(np.int64)
        label = np.eye(3, dtype=np.float32)[action]
        goal = rng.random((length, 2)).astype(np.float32)
        demos.append(Demonstration(observation=obs, goal=goal, action=action, label=label))
    return DemoSet(demos, np.arange(num, dtype=np.int64) % scenes)


def small_config(**overrides) -> BCSearchConfig:
    base = dict(iterations=6, warmup_iterations=2, arch_every=1, chunk_len=8, lanes=3, hidden_size=16,
                checkpoint_every=3, log_every=2, eval_random_archs=0, arch_lr=0.05)
    base.update(overrides)
    return BCSearchConfig(**base)


def make_search(tmp_path, config: BCSearchConfig, seed: int = 0) -> BCSearch:
    torch.manual_seed(123)
    supernet = build_supernet("S", 4, 32, SIZE)
    demos = synthetic_demos(12)
    train, val = split_demonstrations(demos, 0.3, by_scene=False, seed=seed)
    return BCSearch(supernet, train, val, config, seed, tmp_path, progress=False)


def test_split_is_disjoint_by_episode_and_by_scene() -> None:
    demos = synthetic_demos(20, scenes=5)
    train, val = split_demonstrations(demos, 0.3, by_scene=False, seed=1)
    ids = lambda s: {id(d) for d in s.demos}  # noqa: E731
    assert ids(train).isdisjoint(ids(val)) and len(train) + len(val) == 20 and len(val) == 6
    train, val = split_demonstrations(demos, 0.4, by_scene=True, seed=1)
    assert set(train.scenes.tolist()).isdisjoint(set(val.scenes.tolist()))
    assert len(train) + len(val) == 20 and len(val) > 0 and len(train) > 0
    with pytest.raises(EpisodeError, match="split_by_scene"):
        split_demonstrations(DemoSet(demos.demos[:3], np.zeros(3, dtype=np.int64)), 0.3, by_scene=True, seed=0)


def _snapshot(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _changed(before: list[torch.Tensor], module_params) -> bool:
    return any(not torch.equal(b, p.detach()) for b, p in zip(before, module_params))


def test_alternation_touches_only_its_own_parameters(tmp_path) -> None:
    search = make_search(tmp_path, small_config())
    weights = [p.detach().clone() for p in search.supernet.weight_parameters()]
    for _ in range(2):  # give Adam a non-trivial state first
        search.policy_step()
        search.arch_step()

    beta = [b.detach().clone() for b in search.supernet.arch_parameters()]
    policy = _snapshot(search.policy)
    search.arch_step()  # step 1: beta only
    assert _changed(beta, search.supernet.arch_parameters())
    assert not _changed(policy, search.policy.parameters())

    beta = [b.detach().clone() for b in search.supernet.arch_parameters()]
    policy = _snapshot(search.policy)
    search.policy_step()  # step 2: the policy only
    assert _changed(policy, search.policy.parameters())
    assert not _changed(beta, search.supernet.arch_parameters())

    # omega_f never moves, and is not even trainable.
    assert not _changed(weights, search.supernet.weight_parameters())
    assert not any(p.requires_grad for p in search.supernet.weight_parameters())


def test_arch_step_moves_exactly_two_logits_per_layer(tmp_path) -> None:
    search = make_search(tmp_path, small_config(arch_weight_decay=0.0))
    before = [b.detach().clone() for b in search.supernet.arch_parameters()]
    search.arch_step()
    for b0, b1 in zip(before, search.supernet.arch_parameters()):
        moved = (b0 != b1.detach()).sum().item()
        assert moved == 2  # AN-Eq. 11 with N = 2: only the drawn logits get gradient


def test_undrawn_logits_are_bitwise_unchanged_by_an_arch_step(tmp_path) -> None:
    """AN-Eq. 11-12 update the drawn paths "as if the others did not exist": no momentum, no decay for the rest."""
    search = make_search(tmp_path, small_config(arch_weight_decay=1e-2))
    for _ in range(4):  # every logit gets drawn at some point, so Adam has momentum everywhere
        search.policy_step()
        search.arch_step()
    beta = search.supernet.arch_parameters()
    before = [b.detach().clone() for b in beta]
    state = [{k: v.clone() for k, v in search.arch_optimizer.state[b].items()} for b in beta]
    assert any(bool((s["exp_avg"] != 0).any()) for s in state)
    search.arch_step()
    for layer, (b0, b1, s0, choice) in enumerate(zip(before, beta, state, search.two_path.last_paths)):
        drawn = torch.zeros(b0.shape, dtype=torch.bool)
        drawn[list(choice.indices)] = True
        assert drawn.sum() == 2
        assert torch.equal(b1.detach()[~drawn], b0[~drawn]), f"layer {layer}: an undrawn logit moved"
        s1 = search.arch_optimizer.state[b1]
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(s1[key][~drawn], s0[key][~drawn]), f"layer {layer}: undrawn {key} changed"
        assert bool((b1.detach()[drawn] != b0[drawn]).all())
        assert torch.equal(s1["step"][drawn], s0["step"][drawn] + 1)


def test_masked_adam_is_adam_on_the_masked_entries() -> None:
    """All-True masks: torch.optim.Adam. A first draw after k steps elsewhere: Adam's own first step."""
    gen = torch.Generator().manual_seed(0)
    grads = [torch.randn(5, generator=gen) for _ in range(6)]
    ours, ref = torch.zeros(5, requires_grad=True), torch.zeros(5, requires_grad=True)
    masked = MaskedAdam([ours], lr=0.05, betas=(0.5, 0.999), weight_decay=1e-2)
    adam = torch.optim.Adam([ref], lr=0.05, betas=(0.5, 0.999), weight_decay=1e-2)
    for g in grads:
        ours.grad, ref.grad = g.clone(), g.clone()
        masked.step([torch.ones(5, dtype=torch.bool)])
        adam.step()
    torch.testing.assert_close(ours, ref, rtol=1e-6, atol=1e-7)

    late = torch.zeros(5, requires_grad=True)
    masked = MaskedAdam([late], lr=0.05, betas=(0.5, 0.999))
    only_first = torch.tensor([True, False, False, False, False])
    for g in grads[:3]:
        late.grad = g.clone()
        masked.step([only_first])
    late.grad = grads[3].clone()
    masked.step([~only_first])  # entries 1-4 are drawn for the first time: bias correction of step 1
    fresh = torch.zeros(5, requires_grad=True)
    first = torch.optim.Adam([fresh], lr=0.05, betas=(0.5, 0.999))
    fresh.grad = grads[3].clone()
    first.step()
    torch.testing.assert_close(late.detach()[1:], fresh.detach()[1:], rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="2 masks for 1 parameters"):
        masked.step([only_first, only_first])


def test_derivation_is_argmax_of_beta(tmp_path) -> None:
    search = make_search(tmp_path, small_config())
    with torch.no_grad():
        for layer, b in enumerate(search.supernet.arch_parameters()):
            b.zero_()
            b[(layer + 2) % b.numel()] = 1.0
    assert search.supernet.derive() == tuple((layer + 2) % 5 for layer in range(4))
    arch = search.supernet.architecture()
    assert list(arch.indices) == [(layer + 2) % 5 for layer in range(4)]


def test_resume_gives_the_same_search(tmp_path) -> None:
    full = make_search(tmp_path / "full", small_config())
    result_full = full.run(resume=False)

    part = make_search(tmp_path / "part", small_config(iterations=3))
    part.run(resume=False)  # stops at iteration 3 with a checkpoint, as a killed run would have left it
    resumed = make_search(tmp_path / "part", small_config())
    result_resumed = resumed.run(resume=True)

    assert result_full.arch == result_resumed.arch
    for a, b in zip(full.supernet.arch_parameters(), resumed.supernet.arch_parameters()):
        assert torch.equal(a, b)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters()):
        assert torch.equal(a, b)
    assert result_full.history == result_resumed.history
    assert (tmp_path / "part" / "beta_history.json").is_file()


def test_policy_learns_and_validation_loss_is_finite(tmp_path) -> None:
    search = make_search(tmp_path, small_config(iterations=40, warmup_iterations=40, policy_lr=3e-3))
    val = search.val_stream
    demos = DemoSet(val.demos, np.zeros(len(val.demos), dtype=np.int64))
    arch = (4, 2, 2, 2)
    before, _ = bc_validation_loss(search.supernet, search.policy, arch, demos, 8, 3)
    search.run(resume=False)
    after, acc = bc_validation_loss(search.supernet, search.policy, arch, demos, 8, 3)
    assert np.isfinite(after) and after < before
    assert 0.0 <= acc <= 1.0
