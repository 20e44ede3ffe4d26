"""First use (issue 15, items 10, 11 and 15): gymnasium finds the envs without a manual import, Ctrl-C during
parallel collection prints one line, and plain `pytest` collects every test file."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from autonav.utils.workers import ignore_sigint
from stand_ins import TINY_SEARCH

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


# -- item 10 ------------------------------------------------------------------------------------------------------


def fresh_python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT,
                          timeout=120)


def test_gymnasium_makes_the_envs_in_a_fresh_interpreter_without_importing_autonav_envs() -> None:
    done = fresh_python(
        "import sys, gymnasium as gym\n"
        "env = gym.make('autonav.envs:autonav/PointNav-v0', split='val')\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, sorted(obs))\n"
        "print(gym.spec('autonav/ImageNav-v0').entry_point)\n"
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "PointNavEnv ['depth', 'pointgoal_with_gps_compass', 'rgb']" in done.stdout
    assert "autonav.envs.imagenav:ImageNavEnv" in done.stdout


def test_import_autonav_is_enough_for_gymnasium_make() -> None:
    done = fresh_python("import autonav, gymnasium as gym\n"
                        "print(type(gym.make('autonav/PointNav-v0', split='val').unwrapped).__name__)\n")
    assert done.returncode == 0 and done.stdout.strip() == "PointNavEnv", done.stderr[-2000:]


def test_importing_the_envs_package_registers_without_loading_the_simulator() -> None:
    done = fresh_python(
        "import sys, gymnasium as gym, autonav.envs\n"
        "print('autonav/PointNav-v0' in gym.registry, 'pybullet' in sys.modules, 'torch' in sys.modules)\n"
        "from autonav.envs import PointNavEnv\n"
        "print(PointNavEnv.__module__)\n"
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["True", "False", "False", "autonav.envs.pointnav"]


# -- item 11 ------------------------------------------------------------------------------------------------------


def _spawn_workers(pid: int) -> list[int]:
    """PIDs of ``pid``'s multiprocessing pool workers (the resource tracker is a child too, and is not one)."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []
    workers = []
    for child in children:
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmdline:
            workers.append(int(child))
    return workers


def _sleep(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


@pytest.mark.slow
def test_pool_workers_ignore_sigint() -> None:
    with mp.get_context("spawn").Pool(1, initializer=ignore_sigint) as pool:
        pending = pool.apply_async(_sleep, (1.0,))
        worker = _wait_for_workers(os.getpid(), 1)[0]
        os.kill(worker, signal.SIGINT)
        assert pending.get(timeout=60) == 1.0  # the worker kept running its task


def _wait_for_workers(pid: int, count: int, timeout: float = 120.0) -> list[int]:
    deadline = time.time() + timeout
    while time.time() < deadline:
        workers = _spawn_workers(pid)
        if len(workers) >= count:
            return workers
        time.sleep(0.1)
    raise AssertionError(f"no {count} pool workers appeared")


class _PoolAsked(Exception):
    """Raised by the stand-in Pool: the collector got as far as starting its workers."""


def _collect_frames(out: Path) -> None:
    from autonav.auxiliary.collect import CollectionSettings, collect_frames
    from autonav.sim.simulator import SimConfig

    collect_frames(out, "train", 2, 64, 32, workers=2, settings=CollectionSettings(shard_frames=32),
                   sim_config=SimConfig(width=32, height=32), progress=False)


def _collect_search_demos(out: Path) -> None:
    from autonav.policy.demos import collect_demonstrations
    from autonav.sim.simulator import SimConfig

    collect_demonstrations(out, num_episodes=16, num_scenes=2, sim=SimConfig(width=32, height=32), seed=0,
                           bands=["easy"], workers=2, progress=False)


def _collect_multigoal_demos(out: Path) -> None:
    from autonav.sim.simulator import SimConfig
    from autonav.topological.demos import MultiGoalDemoConfig, collect_multigoal_demos

    config = MultiGoalDemoConfig(demos=4, scenes=2, demos_per_shard=2, workers=2)
    collect_multigoal_demos(config, SimConfig(width=32, height=32), out, progress=False)


def _collect_triplets(out: Path) -> None:
    from autonav.sim.simulator import SimConfig
    from autonav.topological.pairs import PairConfig, collect_triplets

    collect_triplets(PairConfig(scenes=2, triplets=8, triplets_per_shard=4, workers=2), SimConfig(width=32, height=32),
                     out, progress=False)


@pytest.mark.parametrize(
    "collect",
    [
        _collect_frames,
        _collect_search_demos,
        _collect_multigoal_demos,
        _collect_triplets,
    ],
    ids=["frames", "search-demos", "multigoal-demos", "triplets"],
)
def test_every_collector_starts_its_pool_with_workers_that_ignore_sigint(tmp_path, monkeypatch, collect) -> None:
    asked: dict[str, object] = {}

    def pool(self: object, processes: int | None = None, initializer: object = None, *args: object,
             **kwargs: object) -> None:
        asked["initializer"] = initializer
        raise _PoolAsked

    monkeypatch.setattr(mp.context.SpawnContext, "Pool", pool)
    with pytest.raises(_PoolAsked):
        collect(tmp_path / "store")
    assert asked["initializer"] is ignore_sigint


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds the pool workers through /proc")
def test_ctrl_c_during_parallel_collection_prints_one_line(tmp_path) -> None:
    """Ctrl-C reaches the whole process group; only the parent may speak, in one line."""
    config = {**TINY_SEARCH, "demos": {"episodes": 48, "scenes": 6, "workers": 2, "max_steps": 300, "bands": ["hard"]}}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(config))
    proc = subprocess.Popen([sys.executable, "-m", "autonav.cli", "search", "--config", str(path), "--out",
                             str(tmp_path / "run"), "--no-progress"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=ENV, cwd=ROOT, start_new_session=True)
    try:
        _wait_for_workers(proc.pid, 2, timeout=300)
        time.sleep(3.0)  # past the workers' start-up, into their first shards
        assert proc.poll() is None, "the collection finished before the interrupt"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err[-2000:]
    assert err.strip() == "autonav search: interrupted (resume with --resume)", err[-3000:]


# -- item 15 ------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_plain_pytest_collects_the_files_that_import_tests_stand_ins() -> None:
    """The console script puts no working directory on sys.path (``python -m pytest`` does)."""
    script = Path(sys.executable).with_name("pytest")
    # Without the script, ``python -P`` (no working directory on sys.path) runs pytest the same way.
    command = [str(script)] if script.is_file() else [
        sys.executable, "-P", "-c", "import sys, pytest; sys.exit(pytest.main())"]
    env = {k: v for k, v in ENV.items() if k != "PYTHONPATH"}  # only what pytest itself puts on sys.path
    done = subprocess.run([*command, "--collect-only", "-q", "-p", "no:cacheprovider",
                           "tests/test_topological_agent.py", "tests/test_topological_imitation.py"],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:]
    assert "error" not in done.stdout.lower().split("\n")[-2], done.stdout[-1000:]
