"""The thread policy: threads x processes <= cores, workers at 1 thread, and the overrides."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from autonav.utils import threads
from autonav.utils.threads import (
    MIN_PARALLEL_THREADS,
    THREADS_ENV,
    configure_threads,
    configure_worker,
    plan_threads,
)


@pytest.fixture(autouse=True)
def _restore(monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    monkeypatch.setenv("OMP_WAIT_POLICY", os.environ.get("OMP_WAIT_POLICY", "PASSIVE"))
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("cores", [1, 2, 3, 4, 8, 16, 64])
def test_threads_times_processes_fit_the_cores(cores):
    for processes in range(1, cores + 1):
        n = plan_threads(processes, cores=cores)
        assert n >= 1 and n * processes <= cores
    # A lone process uses the machine, unless its share is too small to pay for OpenMP (MIN_PARALLEL_THREADS).
    assert plan_threads(1, cores=cores) == (cores if cores >= MIN_PARALLEL_THREADS else 1)
    assert plan_threads(cores + 5, cores=cores) == 1  # more processes than cores: never below 1


def test_small_shares_run_one_thread():
    assert plan_threads(1, cores=2) == 1  # 2 threads were slower than 1 here, quiet and loaded
    assert plan_threads(2, cores=8) == 4
    assert plan_threads(3, cores=8) == 1  # a share of 2


def test_overrides_config_then_flag(monkeypatch):
    assert plan_threads(4, cores=8, threads=3) == 3
    monkeypatch.setenv(THREADS_ENV, "5")
    assert plan_threads(4, cores=8, threads=3) == 5
    monkeypatch.setenv(THREADS_ENV, "zero")
    with pytest.raises(ValueError, match=THREADS_ENV):
        plan_threads(1, cores=2)
    with pytest.raises(ValueError, match="processes"):
        plan_threads(0)


def test_configure_sets_torch_and_child_env(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY")
    monkeypatch.setattr(threads, "available_cores", lambda: 8)
    assert configure_threads(processes=2) == 4 and torch.get_num_threads() == 4
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    configure_worker()
    assert torch.get_num_threads() == 1


@pytest.mark.slow
def test_cli_threads_flag_reaches_torch_and_children():
    code = ("import os, sys, torch; from autonav.cli import main; "
            "sys.argv = ['autonav']; rc = main(['--threads', '1', 'export', '--baseline']); "
            "print(torch.get_num_threads(), os.environ['AUTONAV_THREADS'], os.environ['OMP_WAIT_POLICY'])")
    env = {k: v for k, v in os.environ.items() if k not in (THREADS_ENV, "OMP_WAIT_POLICY")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.strip().splitlines()[-1] == "1 1 PASSIVE"


def test_a_stage_runs_at_the_lone_process_count_whatever_ran_before(monkeypatch):
    monkeypatch.setattr(threads, "available_cores", lambda: 8)
    torch.set_num_threads(1)  # what an earlier stage's env workers left behind
    with threads.stage_threads() as count:
        assert count == torch.get_num_threads() == 8
        torch.set_num_threads(1)  # the stage starts its own workers
    assert torch.get_num_threads() == 1  # the caller's count is restored
    monkeypatch.setenv(THREADS_ENV, "2")
    with threads.stage_threads() as count:
        assert count == torch.get_num_threads() == 2
