"""A batched vector env: W worker processes with K envs each, observations in shared memory.

SB3's ``SubprocVecEnv`` runs one process per env and pickles every observation through a pipe. Here
each worker steps its K envs one after the other and writes their observations straight into shared
arrays (one per observation key, all envs on the first axis); the pipe carries only actions, rewards,
dones and infos. The learner so gets one (N, ...) batch per step for a single batched forward, with
fewer processes than envs. SB3 has no such VecEnv (``SubprocVecEnv`` is one env per process and pipes
the observations), hence this one; it implements SB3's :class:`VecEnv` so every SB3 algorithm and
helper runs on it unchanged.

Semantics copied from ``SubprocVecEnv``: same-step autoreset with ``info["terminal_observation"]`` and
``info["TimeLimit.truncated"]``; ``seed``/``set_options`` apply to the next ``reset`` only;
``reset_infos`` holds each env's last reset info; ``env_method``/``get_attr``/``set_attr``/
``has_attr``/``env_is_wrapped`` reach the envs through ``get_wrapper_attr`` as SB3's do. Two
differences, both safer: a worker's exception is raised in the main process with the worker's
traceback (``SubprocVecEnv`` hangs or dies with ``EOFError``), and workers ignore SIGINT, so Ctrl-C
reaches only the main process, which can then close them cleanly. Workers run one torch thread.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import traceback
import warnings
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import (
    CloudpickleWrapper,
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)
from stable_baselines3.common.vec_env.util import dict_to_obs, obs_space_info

EnvFn = Callable[[], gym.Env]
ObsKey = Any  # a Dict space's key, a Tuple space's index, or None for a plain space


class VecEnvWorkerError(RuntimeError):
    """An env inside a worker raised; the message carries the worker's traceback."""


def split_envs(num_envs: int, num_workers: int) -> list[range]:
    """Contiguous env index ranges, one per worker, sizes differing by at most one."""
    if num_envs < 1 or num_workers < 1:
        raise ValueError(f"need >= 1 env and >= 1 worker, got {num_envs} envs and {num_workers} workers")
    num_workers = min(num_workers, num_envs)
    bounds = np.linspace(0, num_envs, num_workers + 1).round().astype(int)
    return [range(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


class _SharedObs:
    """One shared byte buffer per observation key, viewed as an (N, *shape) array of its dtype."""

    def __init__(self, space: spaces.Space, num_envs: int, ctx: Any) -> None:
        keys, shapes, dtypes = obs_space_info(space)
        self.space = space
        self.layout = [(key, tuple(shapes[key]), np.dtype(dtypes[key])) for key in keys]
        self.num_envs = num_envs
        self.buffers = [ctx.RawArray("b", max(1, num_envs * int(np.prod(shape)) * dtype.itemsize))
                        for _, shape, dtype in self.layout]

    def views(self) -> dict[ObsKey, np.ndarray]:
        """Arrays over the shared buffers (valid in any process the buffers were passed to)."""
        out = {}
        for (key, shape, dtype), buf in zip(self.layout, self.buffers):
            count = self.num_envs * int(np.prod(shape))
            out[key] = np.frombuffer(buf, dtype=dtype, count=count).reshape(self.num_envs, *shape)
        return out


def _write(views: dict[ObsKey, np.ndarray], index: int, obs: Any) -> None:
    if None in views:
        views[None][index] = obs
    else:
        for key, view in views.items():
            view[index] = obs[key]


class _Worker:
    """The envs of one worker process and the commands it answers (run by :func:`_worker_main`)."""

    def __init__(self, env_fns: Sequence[EnvFn], first: int, views: dict[ObsKey, np.ndarray]) -> None:
        from stable_baselines3.common.vec_env.patch_gym import _patch_env

        self.envs = [_patch_env(fn()) for fn in env_fns]
        first_env = self.envs[0]
        for env in self.envs[1:]:
            if env.observation_space != first_env.observation_space or env.action_space != first_env.action_space:
                raise ValueError(f"envs of one worker disagree on spaces: {env.observation_space} / {env.action_space} "
                                 f"vs {first_env.observation_space} / {first_env.action_space}")
        self.first = first
        self.views = views

    def step(self, actions: np.ndarray) -> tuple[list[float], list[bool], list[dict], list[dict | None]]:
        rewards, dones, infos, reset_infos = [], [], [], []
        for i, (env, action) in enumerate(zip(self.envs, actions)):
            obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            reset_info = None  # None: this env did not reset, the main process keeps its last reset info
            if done:
                info["terminal_observation"] = obs
                obs, reset_info = env.reset()
            _write(self.views, self.first + i, obs)
            rewards.append(reward)
            dones.append(done)
            infos.append(info)
            reset_infos.append(reset_info)
        return rewards, dones, infos, reset_infos

    def reset(self, seeds: Sequence[int | None], options: Sequence[dict]) -> list[dict]:
        reset_infos = []
        for i, (env, seed, opts) in enumerate(zip(self.envs, seeds, options)):
            maybe_options = {"options": opts} if opts else {}
            obs, reset_info = env.reset(seed=seed, **maybe_options)
            _write(self.views, self.first + i, obs)
            reset_infos.append(reset_info)
        return reset_infos

    def call(self, cmd: str, local: Sequence[int], data: Any) -> list[Any]:
        """The per-env commands, on the envs with local indices ``local``."""
        from stable_baselines3.common.env_util import is_wrapped

        envs = [self.envs[i] for i in local]
        if cmd == "env_method":
            name, args, kwargs = data
            return [env.get_wrapper_attr(name)(*args, **kwargs) for env in envs]
        if cmd == "get_attr":
            return [env.get_wrapper_attr(data) for env in envs]
        if cmd == "has_attr":
            return [_has_wrapper_attr(env, data) for env in envs]
        if cmd == "set_attr":
            return [setattr(env, data[0], data[1]) for env in envs]  # type: ignore[func-returns-value]
        if cmd == "is_wrapped":
            return [is_wrapped(env, data) for env in envs]
        if cmd == "render":
            return [env.render() for env in envs]
        raise NotImplementedError(f"`{cmd}` is not implemented in the worker")

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _has_wrapper_attr(env: gym.Env, name: str) -> bool:
    try:
        env.get_wrapper_attr(name)
    except AttributeError:
        return False
    return True


def _worker_main(remote: Connection, parent_remote: Connection, env_fns: CloudpickleWrapper, first: int,
                 shared: _SharedObs) -> None:
    """Worker process: 1 torch thread, SIGINT ignored (the main process closes us), answer commands."""
    from autonav.utils.threads import configure_worker

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    configure_worker()
    parent_remote.close()
    worker: _Worker | None = None
    try:
        worker = _Worker(env_fns.var, first, shared.views())
        remote.send(("ok", (worker.envs[0].observation_space, worker.envs[0].action_space)))
    except Exception:  # noqa: BLE001 -- reported to the main process, which raises it
        remote.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            cmd, data = remote.recv()
        except (EOFError, KeyboardInterrupt):
            break
        try:
            if cmd == "step":
                result: Any = worker.step(data)
            elif cmd == "reset":
                result = worker.reset(*data)
            elif cmd == "close":
                worker.close()
                remote.send(("ok", None))
                break
            else:
                result = worker.call(cmd, *data)
            remote.send(("ok", result))
        except Exception:  # noqa: BLE001
            remote.send(("error", traceback.format_exc()))
    remote.close()


class SharedMemoryVecEnv(VecEnv):
    """``len(env_fns)`` envs in ``num_workers`` processes (contiguous blocks), observations in shared memory.

    ``env_fns``: callables returning gymnasium envs, e.g. ``functools.partial(PointNavEnv, cfg, "train")``,
    all with the same spaces. ``start_method`` defaults to SB3's (``forkserver`` where available).
    """

    def __init__(self, env_fns: Sequence[EnvFn], num_workers: int = 1, start_method: str | None = None) -> None:
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self.waiting = False
        self.closed = True  # until the workers are up
        self.blocks = split_envs(len(env_fns), num_workers)
        self._where = [(w, i - block.start) for w, block in enumerate(self.blocks) for i in block]
        self.remotes: list[Connection] = []
        self.processes: list[Any] = []
        spaces_ = self._start(env_fns, ctx)
        self.closed = False
        super().__init__(len(env_fns), *spaces_)

    # ---------------------------------------------------------------------------------------------------
    # start-up

    def _start(self, env_fns: Sequence[EnvFn], ctx: Any) -> tuple[spaces.Space, spaces.Space]:
        """Start the workers; their spaces must match those of one env built here first.

        The shared buffers are sized from the observation space and handed to the workers when they
        start, so one env is built in this process to read the spaces (a ``NavEnv`` builds no scene
        until its first reset, so this costs next to nothing) and closed again.
        """
        probe = env_fns[0]()
        try:
            observation_space, action_space = probe.observation_space, probe.action_space
        finally:
            probe.close()
        self._shared = _SharedObs(observation_space, len(env_fns), ctx)
        self._views = self._shared.views()
        for block in self.blocks:
            remote, work_remote = ctx.Pipe()
            fns = CloudpickleWrapper([env_fns[i] for i in block])
            process = ctx.Process(target=_worker_main, args=(work_remote, remote, fns, block.start, self._shared),
                                  daemon=True)  # daemon: a crashed main process leaves no workers behind
            process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        try:
            worker_spaces = self._gather(self.remotes)
        except VecEnvWorkerError:
            self._terminate()
            raise
        for obs_space, act_space in worker_spaces:
            if obs_space != observation_space or act_space != action_space:
                self._terminate()
                raise ValueError(f"envs disagree on spaces: {obs_space} / {act_space} vs "
                                 f"{observation_space} / {action_space}")
        return observation_space, action_space

    # ---------------------------------------------------------------------------------------------------
    # messaging

    def _gather(self, remotes: Sequence[Connection]) -> list[Any]:
        """Every reply of ``remotes`` (all are read even if one failed, so the pipes stay in step)."""
        replies = [self._receive(remote) for remote in remotes]
        errors = [payload for status, payload in replies if status == "error"]
        if errors:
            raise VecEnvWorkerError(f"an env in a worker process raised:\n{errors[0]}")
        return [payload for _, payload in replies]

    def _receive(self, remote: Connection) -> tuple[str, Any]:
        try:
            return remote.recv()
        except (EOFError, ConnectionResetError):
            process = self.processes[self.remotes.index(remote)]
            process.join(timeout=1.0)
            return "error", f"worker process {process.pid} exited (exit code {process.exitcode})"

    def _per_worker(self, indices: VecEnvIndices) -> dict[int, list[int]]:
        """Worker -> local env indices, in the order of ``indices``."""
        grouped: dict[int, list[int]] = {}
        for i in self._get_indices(indices):
            worker, local = self._where[i]
            grouped.setdefault(worker, []).append(local)
        return grouped

    def _call(self, cmd: str, data: Any, indices: VecEnvIndices = None) -> list[Any]:
        """One per-env command on ``indices``; results in the order of ``indices``."""
        wanted = list(self._get_indices(indices))
        grouped = self._per_worker(wanted)
        for worker, local in grouped.items():
            self.remotes[worker].send((cmd, (local, data)))
        replies = dict(zip(grouped, self._gather([self.remotes[w] for w in grouped])))
        cursor = dict.fromkeys(grouped, 0)
        out = []
        for i in wanted:
            worker = self._where[i][0]
            out.append(replies[worker][cursor[worker]])
            cursor[worker] += 1
        return out

    def _observations(self) -> VecEnvObs:
        """A copy of the shared observations: the next step overwrites the buffers."""
        return dict_to_obs(self.observation_space, {key: view.copy() for key, view in self._views.items()})

    # ---------------------------------------------------------------------------------------------------
    # VecEnv

    def reset(self) -> VecEnvObs:
        for remote, block in zip(self.remotes, self.blocks):
            remote.send(("reset", ([self._seeds[i] for i in block], [self._options[i] for i in block])))
        self.reset_infos = [info for infos in self._gather(self.remotes) for info in infos]
        self._reset_seeds()  # seeds and options are used once, as in SB3
        self._reset_options()
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        for remote, block in zip(self.remotes, self.blocks):
            remote.send(("step", actions[block.start:block.stop]))
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        try:
            results = self._gather(self.remotes)
        finally:
            self.waiting = False
        rewards, dones, infos = [], [], []
        for block, (rews, dns, infs, reset_infos) in zip(self.blocks, results):
            rewards += rews
            dones += dns
            infos += infs
            for i, reset_info in zip(block, reset_infos):
                if reset_info is not None:
                    self.reset_infos[i] = reset_info
        return self._observations(), np.stack(rewards), np.stack(dones), infos

    def close(self) -> None:
        if self.closed:
            return
        if self.waiting:  # the replies of the last step_async are still in the pipes
            for remote in self.remotes:
                self._receive(remote)
        for remote in self.remotes:
            try:
                remote.send(("close", None))
            except OSError:  # the worker is gone already
                pass
        for remote in self.remotes:
            self._receive(remote)
        for process in self.processes:
            process.join(timeout=10.0)
        self._terminate()

    def _terminate(self) -> None:
        """Stop the workers that are still running and release the pipes."""
        for process in self.processes:
            if process.is_alive():
                process.terminate()
                process.join()
        for remote in self.remotes:
            remote.close()
        self.closed = True

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            warnings.warn(f"The render mode is {self.render_mode}, but this method assumes it is `rgb_array` "
                          "to obtain images.")
            return [None for _ in range(self.num_envs)]
        return self._call("render", None)

    def has_attr(self, attr_name: str) -> bool:
        return all(self._call("has_attr", attr_name))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._call("get_attr", attr_name, indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._call("set_attr", (attr_name, value), indices)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        return self._call("env_method", (method_name, method_args, method_kwargs), indices)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._call("is_wrapped", wrapper_class, indices)


def make_vec_env(env_fns: Sequence[EnvFn], num_workers: int | None = None,
                 start_method: str | None = None) -> SharedMemoryVecEnv:
    """A :class:`SharedMemoryVecEnv` with ``num_workers`` processes (default: :func:`default_workers`)."""
    workers = default_workers(len(env_fns)) if num_workers is None else num_workers
    return SharedMemoryVecEnv(env_fns, workers, start_method)


def make_vec_env_groups(env_fns: Sequence[EnvFn], num_workers: int, groups: int,
                        start_method: str | None = None) -> list[SharedMemoryVecEnv]:
    """``groups`` vector envs over contiguous blocks of ``env_fns``, the workers shared out between them.

    For a pipelined rollout (:class:`autonav.rl.RolloutCollector` with env groups): while the learner
    encodes one group's observations, the other group's workers render. Needs at least one env and one
    worker per group.
    """
    if groups < 1 or groups > min(len(env_fns), num_workers):
        raise ValueError(f"env groups: expected 1 to min(envs={len(env_fns)}, workers={num_workers}), got {groups}")
    env_blocks, worker_blocks = split_envs(len(env_fns), groups), split_envs(num_workers, groups)
    made: list[SharedMemoryVecEnv] = []
    try:
        for envs, workers in zip(env_blocks, worker_blocks):
            made.append(SharedMemoryVecEnv([env_fns[i] for i in envs], len(workers), start_method))
    except BaseException:
        for vec in made:
            vec.close()
        raise
    return made


def default_workers(num_envs: int, cores: int | None = None) -> int:
    """Worker processes for ``num_envs`` envs: one per core, never more than envs."""
    from autonav.utils.threads import available_cores

    return max(1, min(num_envs, cores or available_cores()))
