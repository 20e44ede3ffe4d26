"""The shared-memory vector env: the same data as single envs, SB3's autoreset, SB3 VecEnv conformance."""

from __future__ import annotations

import os
import signal
import time
from functools import partial

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from autonav.envs import PointNavConfig, PointNavEnv
from autonav.envs.vector import SharedMemoryVecEnv, VecEnvWorkerError, default_workers, make_vec_env, split_envs
from autonav.sim.simulator import SimConfig

pytestmark = pytest.mark.slow  # worker processes per test: skipped by scripts/test.sh --fast

START = "spawn"  # what the library default (forkserver) also does: pickle the env fns into fresh processes


class CountEnv(gym.Env):
    """Tiny deterministic env: terminates after ``1 + seed % 3`` + k steps, truncates at ``limit``."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, limit: int = 4, fail_at: int | None = None, render_mode: str | None = None,
                 exit_at: int | None = None) -> None:
        self.observation_space = spaces.Dict({
            "img": spaces.Box(0, 255, (36, 36, 3), np.uint8),  # 36: the least NatureCNN takes
            "vec": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            "last": spaces.Discrete(5),
        })
        self.action_space = spaces.Discrete(3)
        self.limit, self.fail_at, self.exit_at, self.render_mode = limit, fail_at, exit_at, render_mode
        self.tag = "plain"
        self.t = self.goal = 0

    def _obs(self) -> dict:
        img = np.full((36, 36, 3), (self.t * 37 + self.goal) % 256, np.uint8)
        return {"img": img, "vec": np.array([self.t, self.goal], np.float32), "last": np.int64(self.t % 5)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.goal = int(self.np_random.integers(1, 6)) + int((options or {}).get("extra", 0))
        return self._obs(), {"goal": self.goal}

    def step(self, action):
        self.t += 1
        if self.fail_at is not None and self.t == self.fail_at:
            raise RuntimeError("boom in CountEnv.step")
        if self.exit_at is not None and self.t == self.exit_at:
            os._exit(3)  # a crash (segfault, OOM kill) rather than an exception
        terminated = self.t >= self.goal
        truncated = not terminated and self.t >= self.limit
        return self._obs(), float(action) - 0.1 * self.t, terminated, truncated, {"t": self.t}

    def render(self):
        return np.zeros((2, 2, 3), np.uint8)

    def double(self, x: int) -> int:
        return 2 * x

    @staticmethod
    def torch_threads() -> int:
        import torch

        return torch.get_num_threads()


def _assert_same_obs(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _assert_same_infos(a: list[dict], b: list[dict]) -> None:
    for ia, ib in zip(a, b):
        assert ia.keys() == ib.keys()
        for key in ia:
            if key == "terminal_observation":
                _assert_same_obs(ia[key], ib[key])
            else:
                assert ia[key] == ib[key] or (ia[key] != ia[key] and ib[key] != ib[key]), key  # NaN == NaN


def _rollout(vec: VecEnv, actions: np.ndarray, seed: int) -> list:
    vec.seed(seed)
    out = [vec.reset(), list(vec.reset_infos)]
    for a in actions:
        obs, rewards, dones, infos = vec.step(a)
        out.append((obs, rewards, dones, infos, list(vec.reset_infos)))
    return out


def _compare(ours: list, ref: list) -> None:
    _assert_same_obs(ours[0], ref[0])
    assert ours[1] == ref[1]
    for (o1, r1, d1, i1, ri1), (o2, r2, d2, i2, ri2) in zip(ours[2:], ref[2:]):
        _assert_same_obs(o1, o2)
        # DummyVecEnv keeps rewards in a float32 buffer; SubprocVecEnv (and we) np.stack what the envs return
        np.testing.assert_array_equal(r1.astype(np.float32), r2)
        np.testing.assert_array_equal(d1, d2)
        assert r1.dtype == np.float64 and d1.dtype == d2.dtype == np.bool_
        _assert_same_infos(i1, i2)
        assert ri1 == ri2


@pytest.mark.parametrize("num_envs,workers", [(5, 2), (4, 1)])
def test_autoreset_matches_dummy_vec_env(num_envs, workers):
    fns = [partial(CountEnv, limit=3 + i % 2) for i in range(num_envs)]
    actions = np.random.default_rng(0).integers(0, 3, size=(14, num_envs))
    vec = SharedMemoryVecEnv(fns, workers, start_method=START)
    try:
        assert len(vec.processes) == workers and vec.num_envs == num_envs
        ours = _rollout(vec, actions, seed=3)
    finally:
        vec.close()
    ref = _rollout(DummyVecEnv(fns), actions, seed=3)
    _compare(ours, ref)
    dones = np.array([step[2] for step in ours[2:]])
    truncs = [info["TimeLimit.truncated"] for step in ours[2:] for info in step[3]]
    assert dones.sum() > num_envs and any(truncs) and not all(truncs)  # both kinds of episode end happened


def test_pointnav_matches_single_envs_for_the_same_seeds():
    cfg = PointNavConfig(sim=SimConfig(width=32, height=32), max_steps=6)
    fns = [partial(PointNavEnv, cfg, "train") for _ in range(4)]
    actions = np.random.default_rng(1).integers(0, 3, size=(9, 4))
    vec = SharedMemoryVecEnv(fns, 2, start_method=START)
    try:
        ours = _rollout(vec, actions, seed=11)
    finally:
        vec.close()
    ref = _rollout(DummyVecEnv(fns), actions, seed=11)
    _compare(ours, ref)
    assert ours[0]["rgb"].shape == (4, 32, 32, 3) and ours[0]["depth"].dtype == np.float32
    assert any(step[2].any() for step in ours[2:])  # max_steps=6: every env truncated once


def test_returned_observations_are_copies():
    vec = SharedMemoryVecEnv([CountEnv, CountEnv], 2, start_method=START)
    try:
        first = vec.reset()
        snapshot = {k: v.copy() for k, v in first.items()}
        vec.step(np.zeros(2, int))
        _assert_same_obs(first, snapshot)  # the next step did not overwrite what we were given
    finally:
        vec.close()


def test_methods_attributes_seeds_and_options():
    vec = SharedMemoryVecEnv([CountEnv] * 5, 2, start_method=START)
    try:
        assert vec.get_attr("tag") == ["plain"] * 5
        vec.set_attr("tag", "x", indices=[4, 0])
        assert vec.get_attr("tag", indices=[4, 1, 0]) == ["x", "plain", "x"]
        assert vec.env_method("double", 3, indices=[3, 2]) == [6, 6]
        assert vec.env_method("double", x=1) == [2] * 5
        assert vec.has_attr("limit") and not vec.has_attr("nope")
        assert vec.env_is_wrapped(gym.Wrapper) == [False] * 5
        assert vec.render_mode is None
        vec.set_options({"extra": 10})
        vec.seed(0)
        vec.reset()
        assert all(info["goal"] > 10 for info in vec.reset_infos)
        vec.reset()  # options and seeds are used once
        assert all(info["goal"] <= 5 for info in vec.reset_infos)
    finally:
        vec.close()


def test_render_images():
    vec = SharedMemoryVecEnv([partial(CountEnv, render_mode="rgb_array")] * 3, 2, start_method=START)
    try:
        vec.reset()
        assert [img.shape for img in vec.get_images()] == [(2, 2, 3)] * 3
        assert vec.render().shape[-1] == 3
    finally:
        vec.close()


def test_worker_error_is_raised_here_with_its_traceback():
    vec = SharedMemoryVecEnv([CountEnv, partial(CountEnv, limit=9, fail_at=1)], 2, start_method=START)
    try:
        vec.reset()
        with pytest.raises(VecEnvWorkerError, match="boom in CountEnv.step"):
            vec.step(np.zeros(2, int))
    finally:
        vec.close()
    assert all(not p.is_alive() for p in vec.processes)


def test_dead_worker_is_reported_not_hung():
    vec = SharedMemoryVecEnv([CountEnv, partial(CountEnv, limit=9, exit_at=1)], 2, start_method=START)
    vec.reset()
    with pytest.raises(VecEnvWorkerError, match="exited \\(exit code 3\\)"):
        vec.step(np.zeros(2, int))
    vec.close()
    assert vec.closed and all(not p.is_alive() for p in vec.processes)


def test_workers_ignore_sigint_and_run_one_thread():
    vec = SharedMemoryVecEnv([CountEnv] * 2, 2, start_method=START)
    try:
        for process in vec.processes:
            os.kill(process.pid, signal.SIGINT)
        time.sleep(0.2)
        assert all(p.is_alive() for p in vec.processes)
        vec.reset()
        vec.step(np.zeros(2, int))  # the workers still answer
        assert vec.env_method("torch_threads") == [1, 1]
    finally:
        vec.close()


def test_sb3_ppo_and_evaluate_policy_run_on_it():
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecMonitor

    vec = VecMonitor(make_vec_env([CountEnv] * 4, num_workers=2, start_method=START))
    try:
        model = PPO("MultiInputPolicy", vec, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
        model.learn(64)
        mean, _ = evaluate_policy(model, vec, n_eval_episodes=6)
        assert np.isfinite(mean)
    finally:
        vec.close()


def test_layout_helpers():
    assert [len(b) for b in split_envs(5, 2)] == [2, 3] or [len(b) for b in split_envs(5, 2)] == [3, 2]
    assert [len(b) for b in split_envs(2, 4)] == [1, 1]
    assert sum(len(b) for b in split_envs(17, 3)) == 17
    assert default_workers(8, cores=2) == 2 and default_workers(1, cores=2) == 1
    with pytest.raises(ValueError):
        split_envs(0, 1)
