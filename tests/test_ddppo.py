"""DD-PPO (Wijmans et al. 2020) in :func:`autonav.rl.train_ppo`: 2 gloo ranks x 2 envs equal 1 process x 4
envs, the ranks stay identical, rank 0 alone writes the checkpoint that both resume from, and the
preemption threshold cuts a straggler's rollout short.

Each rank (a forked process, :func:`_spawn`) gets torchrun's environment and joins through
:func:`autonav.utils.distributed.init_distributed`, as under ``torchrun --nproc-per-node 2``
(as tests/test_distributed.py does with spawned ones).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from autonav.policy import POINTGOAL_DIM, POINTGOAL_KEY, Agent, RecurrentPolicy
from autonav.rl import CHECKPOINT_NAME, PPOConfig, RolloutCollector, make_optimizer, train_ppo
from autonav.utils import distributed as D
from autonav.utils.checkpoint import load_checkpoint
from stand_ins import TinyEncoder
from tests.test_distributed import _free_port, _join

WORLD = 2
ENVS_PER_RANK = 2
SIZE = 8


# -- toys ------------------------------------------------------------------------------------------------
class IndexedEnv(gym.Env):
    """Deterministic (seeds are ignored): what global env ``index`` shows and pays depends on its index and
    step only, so rank ``r``'s envs ``2r, 2r + 1`` are those envs of one process with all four. Odd envs
    are truncated (bootstrapped), even ones terminate; ``sleep`` makes a straggler."""

    def __init__(self, index: int, sleep: float = 0.0) -> None:
        self.index, self.sleep = index, sleep
        self.length = 3 + index % 3
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8),
            "depth": spaces.Box(0.0, 1.0, (SIZE, SIZE, 1), np.float32),
            POINTGOAL_KEY: spaces.Box(-np.inf, np.inf, (2,), np.float32),
        })
        self.action_space = spaces.Discrete(3)
        self._t = 0

    def _obs(self) -> dict[str, np.ndarray]:
        i, t = self.index, self._t
        ramp = np.arange(SIZE * SIZE * 3).reshape(SIZE, SIZE, 3)
        return {
            "rgb": ((ramp * (i + 1) + 17 * t) % 256).astype(np.uint8),
            "depth": np.full((SIZE, SIZE, 1), (t + 1) / 10, dtype=np.float32),
            POINTGOAL_KEY: np.array([i + 1 - 0.2 * t, 0.7 * i - 1.0], dtype=np.float32),
        }

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        if self.sleep:
            time.sleep(self.sleep)
        self._t += 1
        reward = float(action == self.index % 3) - 0.1 * self._t + 0.3 * self.index
        end = self._t >= self.length
        truncate = bool(self.index % 2)
        return self._obs(), reward, end and not truncate, end and truncate, {"success": float(end), "spl": 0.5}


class GreedyPolicy(RecurrentPolicy):
    """Acts by argmax: the ranks' separate sampling generators then cannot make their episodes differ from
    the single process's, so the two runs see the same rollouts (the update is still PPO's)."""

    def act(self, *args: Any, **kwargs: Any) -> Any:
        return super().act(*args, **{**kwargs, "deterministic": True})


def _agent(greedy: bool = False, perturb: int | None = None) -> Agent:
    """A tiny agent, the same on every rank; ``perturb`` shifts the policy's weights (a different start)."""
    torch.manual_seed(0)
    policy = (GreedyPolicy if greedy else RecurrentPolicy)(8, POINTGOAL_DIM, 3, hidden_size=16, goal_embed_dim=8,
                                                         action_embed_dim=4)
    agent = Agent(TinyEncoder(), policy, freeze_encoder=True)
    if perturb is not None:
        gen = torch.Generator().manual_seed(perturb)
        with torch.no_grad():
            for p in agent.policy.parameters():
                p.add_(torch.randn(p.shape, generator=gen))
    return agent


def _venv(first: int, n: int, sleep: float = 0.0) -> DummyVecEnv:
    return DummyVecEnv([lambda i=i: IndexedEnv(i, sleep) for i in range(first, first + n)])


EQUIVALENCE = dict(num_steps=6, num_epochs=2, num_minibatches=2, lr=1e-3, norm_adv=True, critic_warmup_updates=1,
                   critic_warmup_epochs=2, checkpoint_interval=1, max_grad_norm=0.5)
"""The run compared between 2 ranks and one process: one warm-up and one PPO update (24 steps)."""


# -- spawning (ports and torchrun's environment as tests/test_distributed.py gives them) ----------------
def _spawn(fn: Any, *args: Any) -> None:
    """Fork the ranks: they inherit this process's imports (a spawned rank re-imports torch, and its first
    Adam imports torch._dynamo: ~15 s on 2 loaded cores). Safe here: CPU only, one torch thread, and no
    process group or store exists in the parent."""
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # its lazy imports happen once, here
    mp.start_processes(fn, args=(_free_port(), *args), nprocs=WORLD, join=True, start_method="fork")


class _Stop(Exception):
    pass


class _Writer:
    def __init__(self) -> None:
        self.scalars: list[tuple[str, float, int]] = []

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.scalars.append((tag, float(value), int(step)))


# -- workers (module level: spawn pickles them by name) ------------------------------------------------
def _equivalence_worker(rank: int, port: int, out: str) -> None:
    _join(rank, port)
    try:
        agent = _agent(greedy=True, perturb=None if rank == 0 else 123)  # rank 1 must take rank 0's weights
        env = _venv(rank * ENVS_PER_RANK, ENVS_PER_RANK)
        result = train_ppo(agent, env, PPOConfig(**EQUIVALENCE), total_steps=24, out_dir=Path(out) / "run",
                           progress=False)
        torch.save({"policy": agent.policy.state_dict(), "result": result}, Path(out) / f"rank{rank}.pt")
    finally:
        D.destroy()


def _resume_worker(rank: int, port: int, out: str, phase: str) -> None:
    import autonav.rl.trainer as trainer

    _join(rank, port)
    try:
        writes: list[str] = []
        save = trainer.save_checkpoint

        def recording(path: Any, state: dict) -> None:
            writes.append(str(path))
            save(path, state)

        trainer.save_checkpoint = recording
        config = PPOConfig(num_steps=4, num_epochs=2, num_minibatches=2, checkpoint_interval=1,
                           critic_warmup_updates=1)
        calls: list[tuple[int, int]] = []

        def stop_after(last: int) -> Any:
            def callback(update: int, global_step: int) -> None:
                calls.append((update, global_step))
                if update == last:
                    raise _Stop
            return callback

        record: dict[str, Any] = {}
        if phase == "first":
            writer = _Writer()  # handed to both ranks: rank 1 must not log
            straight = _agent()
            record["straight"] = train_ppo(straight, _venv(rank * 2, 2), config, 3 * 16, Path(out) / "a",
                                           writer=writer, progress=False, callback=stop_after(-1), callback_every=1)
            record["straight_policy"] = straight.policy.state_dict()
            record["scalars"] = len(writer.scalars)
            try:  # interrupted after update 1, whose checkpoint is written
                train_ppo(_agent(), _venv(rank * 2, 2), config, 3 * 16, Path(out) / "b", progress=False,
                          callback=stop_after(1), callback_every=1)
            except _Stop:
                pass
        else:  # other initial weights on each rank: everything must come from rank 0's checkpoint
            resumed = _agent(perturb=rank + 7)
            record["resumed"] = train_ppo(resumed, _venv(rank * 2, 2), config, 3 * 16, Path(out) / "b", resume=True,
                                          progress=False, callback=stop_after(-1), callback_every=1)
            record["resumed_policy"] = resumed.policy.state_dict()
        record["writes"], record["calls"] = writes, calls
        torch.save(record, Path(out) / f"{phase}{rank}.pt")
    finally:
        D.destroy()


def _preempt_worker(rank: int, port: int, out: str) -> None:
    import autonav.rl.trainer as trainer

    _join(rank, port)
    try:
        lengths: list[int] = []
        update = trainer.ppo_update

        def spy(policy: Any, optimizer: Any, rollout: Any, *args: Any) -> Any:
            lengths.append(rollout.num_steps)
            return update(policy, optimizer, rollout, *args)

        trainer.ppo_update = spy
        record: dict[str, Any] = {}
        sleep = 0.05 if rank == 1 else 0.0  # rank 1 is the straggler
        for name, threshold, updates in (("off", None, 1), ("on", 0.5, 2)):
            lengths.clear()
            agent = _agent()
            config = PPOConfig(num_steps=16, num_epochs=1, num_minibatches=2, preempt_threshold=threshold,
                               preempt_min_fraction=0.25)
            result = train_ppo(agent, _venv(rank * 2, 2, sleep), config, updates * 2 * 2 * 16, Path(out) / name,
                               progress=False)
            record[name] = {"lengths": list(lengths), "policy": agent.policy.state_dict(), "result": result}
        torch.save(record, Path(out) / f"preempt{rank}.pt")
    finally:
        D.destroy()


UNEQUAL = dict(num_steps=6, num_epochs=1, num_minibatches=1, lr=1e-3, norm_adv=True)
"""One PPO step on rollouts of 6 (rank 0) and 3 (rank 1, as if preempted) steps."""


def _unequal_worker(rank: int, port: int, out: str) -> None:
    from autonav.rl import compute_gae, ppo_update

    _join(rank, port)
    try:
        agent = _agent()
        agent.encoder.eval()
        config = PPOConfig(**UNEQUAL)
        collector = RolloutCollector(agent, _venv(rank * 2, 2), config.num_steps, torch.Generator().manual_seed(rank))
        collector.reset(seed=rank)
        rollout, _ = collector.collect(stop=lambda t: rank == 1 and t >= 3)
        gae = compute_gae(rollout.rewards, rollout.values, rollout.masks, rollout.last_value, rollout.last_mask,
                          config.gamma, config.gae_lambda, bootstrap=rollout.bootstrap)
        stats = ppo_update(agent.policy, make_optimizer(agent.policy, config), rollout, gae.advantages, gae.returns,
                           config, np.random.default_rng(0))
        torch.save({"rollout": rollout, "advantages": gae.advantages, "returns": gae.returns, "stats": stats,
                    "policy": agent.policy.state_dict()}, Path(out) / f"unequal{rank}.pt")
    finally:
        D.destroy()


def _error_worker(rank: int, port: int, out: str) -> None:
    _join(rank, port)
    try:
        errors = []
        for config, envs in ((PPOConfig(num_steps=2, num_minibatches=3), 2),  # 3 > 2 per rank (4 in all)
                             (PPOConfig(num_steps=2), 2 - rank)):  # unequal shares
            try:
                train_ppo(_agent(), _venv(rank * 2, envs), config, 100, Path(out) / f"bad{rank}", progress=False)
            except ValueError as err:
                errors.append(str(err))
        torch.save(errors, Path(out) / f"errors{rank}.pt")
    finally:
        D.destroy()


# -- tests ---------------------------------------------------------------------------------------------
def _worst_difference(got: dict[str, torch.Tensor], want: dict[str, torch.Tensor]) -> float:
    return max(float((got[k].float() - v.float()).abs().max()) for k, v in want.items())


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_two_ranks_equal_one_process_with_all_envs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The issue's evidence: 2 ranks x 2 envs take the first update of 1 process x 4 envs (warm-up included)."""
    import autonav.rl.ppo as ppo

    _spawn(_equivalence_worker, str(tmp_path))
    # The single process draws the same partitions from the same rng and takes each global minibatch whole:
    # the union of the ranks' j-th groups (rank r's local env e is global env 2r + e).
    split = ppo.env_minibatches

    def global_minibatches(num_envs: int, num_minibatches: int, rng: np.random.Generator) -> list[np.ndarray]:
        local = split(num_envs // WORLD, num_minibatches, rng)
        return [np.concatenate([g + r * ENVS_PER_RANK for r in range(WORLD)]) for g in local]

    monkeypatch.setattr(ppo, "env_minibatches", global_minibatches)
    single = _agent(greedy=True)
    reference = train_ppo(single, _venv(0, WORLD * ENVS_PER_RANK), PPOConfig(**EQUIVALENCE), total_steps=24,
                          out_dir=tmp_path / "single", progress=False)

    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in range(WORLD)]
    worst = max(_worst_difference(r["policy"], single.policy.state_dict()) for r in ranks)
    print(f"largest parameter difference, 2 ranks x 2 envs vs 1 process x 4 envs after one update: {worst:.3e}")
    assert worst < 1e-6
    assert _same(ranks[0]["policy"], ranks[1]["policy"])  # bitwise: the same averaged steps on both ranks
    assert _worst_difference(ranks[0]["policy"], _agent(greedy=True).policy.state_dict()) > 1e-4  # it learned
    for r in ranks:
        got, want = r["result"], reference
        assert got["updates"] == want["updates"] == 1 and got["global_step"] == want["global_step"] == 24
        assert got["episodes"] == want["episodes"] > 0
        for key in ("episode_return", "success", "spl"):
            assert got[key] == pytest.approx(want[key], abs=1e-6), key
        for key, value in want["stats"].items():  # global means: losses, KL, clip fraction, explained variance
            assert got["stats"][key] == pytest.approx(value, rel=1e-5, abs=1e-6), key
    assert load_checkpoint(tmp_path / "run" / CHECKPOINT_NAME)["update"] == 1


def test_ranks_stay_identical_rank0_writes_and_both_resume(tmp_path: Path) -> None:
    _spawn(_resume_worker, str(tmp_path), "first")
    first = [torch.load(tmp_path / f"first{r}.pt", weights_only=False) for r in range(WORLD)]
    assert _same(first[0]["straight_policy"], first[1]["straight_policy"])
    # only rank 0 writes (warm-up + 3 updates in "a", warm-up + update 1 in "b") and logs
    assert len(first[0]["writes"]) == 4 + 2 and first[1]["writes"] == []
    assert first[0]["scalars"] > 0 and first[1]["scalars"] == 0
    batch = WORLD * 2 * 4  # global_step counts both ranks' steps
    for r in first:
        assert r["straight"]["global_step"] == 3 * batch and r["straight"]["updates"] == 3
        assert r["calls"] == [(1, batch), (2, 2 * batch), (3, 3 * batch), (1, batch)]  # callback on every rank
    assert load_checkpoint(tmp_path / "b" / CHECKPOINT_NAME)["update"] == 1

    _spawn(_resume_worker, str(tmp_path), "resume")
    resumed = [torch.load(tmp_path / f"resume{r}.pt", weights_only=False) for r in range(WORLD)]
    assert len(resumed[0]["writes"]) == 2 and resumed[1]["writes"] == []
    for r in resumed:
        assert r["calls"] == [(2, 2 * batch), (3, 3 * batch)] and r["resumed"]["global_step"] == 3 * batch
        # each rank continued its own sampling stream from the checkpoint: bitwise the uninterrupted run
        assert _same(r["resumed_policy"], first[0]["straight_policy"])
    assert load_checkpoint(tmp_path / "b" / CHECKPOINT_NAME)["update"] == 3


@pytest.mark.slow
def test_preemption_cuts_the_straggler_short(tmp_path: Path) -> None:
    _spawn(_preempt_worker, str(tmp_path))
    fast, slow = (torch.load(tmp_path / f"preempt{r}.pt", weights_only=False) for r in range(WORLD))
    assert fast["off"]["lengths"] == slow["off"]["lengths"] == [16]  # no threshold: nothing is cut
    assert fast["off"]["result"]["global_step"] == 2 * 2 * 16
    print(f"rollout lengths with preempt_threshold=0.5: rank 0 {fast['on']['lengths']}, "
          f"slow rank 1 {slow['on']['lengths']}")
    assert fast["on"]["lengths"] == [16, 16]
    assert all(4 <= n < 16 for n in slow["on"]["lengths"]), slow["on"]["lengths"]  # >= 25 % of 16, then stopped
    for name in ("off", "on"):
        assert _same(fast[name]["policy"], slow[name]["policy"])
        assert fast[name]["result"]["stats"] == slow[name]["result"]["stats"]
    steps = sum(2 * (a + b) for a, b in zip(fast["on"]["lengths"], slow["on"]["lengths"]))
    assert fast["on"]["result"]["global_step"] == slow["on"]["result"]["global_step"] == steps
    assert np.isfinite(fast["on"]["result"]["stats"]["policy_loss"])


def _reference_step(agent: Agent, parts: list[dict[str, Any]], config: PPOConfig) -> dict[str, float]:
    """One PPO step on the union of rollouts of different lengths, written sample by sample: the gradient of
    the mean loss over all their samples, with advantages normalised over all of them."""
    rollouts = [part["rollout"] for part in parts]
    new = [agent.policy.evaluate_actions(r.features, r.goals, r.prev_actions, r.hidden0, r.masks, r.actions)
           for r in rollouts]

    def cat(tensors: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat([t.flatten() for t in tensors])

    ratio = (cat([n.log_prob for n in new]) - cat([r.log_probs for r in rollouts])).exp()
    adv = cat([part["advantages"] for part in parts])
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    clip = config.clip_coef
    policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip, 1 + clip)).mean()
    value, old, ret = cat([n.value for n in new]), cat([r.values for r in rollouts]), cat([p["returns"] for p in parts])
    value_loss = 0.5 * torch.max((value - ret) ** 2, (old + (value - old).clamp(-clip, clip) - ret) ** 2).mean()
    entropy = cat([n.entropy for n in new]).mean()
    optimizer = make_optimizer(agent.policy, config)
    (policy_loss - config.entropy_coef * entropy + config.value_coef * value_loss).backward()
    torch.nn.utils.clip_grad_norm_(agent.policy.parameters(), config.max_grad_norm)
    optimizer.step()
    return {"policy_loss": float(policy_loss.detach()), "value_loss": float(value_loss.detach()),
            "entropy": float(entropy.detach())}


def test_unequal_rollouts_weight_every_sample_alike(tmp_path: Path) -> None:
    """A preempted rank's shorter rollout: the averaged gradient is still the global per-sample mean's."""
    _spawn(_unequal_worker, str(tmp_path))
    parts = [torch.load(tmp_path / f"unequal{r}.pt", weights_only=False) for r in range(WORLD)]
    assert [p["rollout"].num_steps for p in parts] == [6, 3]
    single = _agent()
    want = _reference_step(single, parts, PPOConfig(**UNEQUAL))
    worst = max(_worst_difference(p["policy"], single.policy.state_dict()) for p in parts)
    print(f"largest parameter difference, rollouts of 6 and 3 steps vs their sample-wise union: {worst:.3e}")
    assert worst < 1e-6 and _same(parts[0]["policy"], parts[1]["policy"])
    for key, value in want.items():
        assert parts[0]["stats"][key] == parts[1]["stats"][key] == pytest.approx(value, rel=1e-5, abs=1e-6), key


def test_num_minibatches_above_the_envs_of_a_rank_is_one_line(tmp_path: Path) -> None:
    _spawn(_error_worker, str(tmp_path))
    for rank in range(WORLD):
        too_many, unequal = torch.load(tmp_path / f"errors{rank}.pt")
        assert "num_minibatches=3" in too_many and "2 envs per rank" in too_many and "\n" not in too_many
        assert "same number of envs" in unequal and "[2, 1]" in unequal and "\n" not in unequal
        assert not (tmp_path / f"bad{rank}").exists()


# -- world of one ----------------------------------------------------------------------------------------
@torch.no_grad()
def test_collector_stop_ends_the_rollout_and_the_next_one_continues() -> None:
    agent = _agent()
    agent.encoder.eval()
    collector = RolloutCollector(agent, _venv(0, 3), 8, torch.Generator().manual_seed(0))
    collector.reset(seed=0)
    asked: list[int] = []
    short, _ = collector.collect(stop=lambda t: asked.append(t) or t >= 3)
    assert asked == [1, 2, 3] and short.num_steps == 3 and short.num_envs == 3
    assert short.bootstrap.shape == short.masks.shape == (3, 3) and short.last_value.shape == (3,)
    nxt, _ = collector.collect()
    assert nxt.num_steps == 8
    # the cut rollout bootstraps from the state the next one starts in: same value, same carried state
    torch.testing.assert_close(short.last_value, nxt.values[0], rtol=0, atol=1e-6)
    assert torch.equal(nxt.masks[0], short.last_mask)


def test_preemption_is_ignored_in_a_world_of_one(tmp_path: Path) -> None:
    weights = []
    for threshold in (None, 0.6):
        agent = _agent()
        config = PPOConfig(num_steps=4, num_epochs=1, num_minibatches=2, preempt_threshold=threshold)
        train_ppo(agent, _venv(0, 2), config, 16, tmp_path / str(threshold), progress=False)
        weights.append(agent.policy.state_dict())
    assert _same(*weights)
