"""Independent trials, sequentially and on Ray (autonav.utils.trials; benchmarks/evidence/compare.py --ray)."""

from __future__ import annotations

import json
import os
import socket
import sys
from pathlib import Path

import pytest

from autonav.errors import AutonavError
from autonav.utils.trials import LOCAL, Trial, TrialError, check_reachable, run_trials

pytestmark = pytest.mark.slow  # Ray trials: skipped by scripts/test.sh --fast


def square(trial: Trial) -> dict:
    """A trivial trial: writes its result into its folder and returns it."""
    result = {"name": trial.name, "value": trial.args["x"] ** 2}
    (trial.out / "result.json").write_text(json.dumps(result))
    return result


def dies_once(trial: Trial) -> dict:
    """Kills its worker process on the first attempt (a marker file remembers it), then succeeds."""
    marker = trial.out / "died"
    if trial.args.get("die") and not marker.exists():
        marker.write_text("1")
        os._exit(1)
    return square(trial)


def fails(trial: Trial) -> None:
    raise AutonavError(f"{trial.name}: bad input")


def _trials(tmp_path: Path, **extra) -> list[Trial]:
    return [Trial(f"t{i}", tmp_path / f"t{i}", {"x": i + 2, **extra}) for i in range(2)]


def _no_ray(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError


def test_sequential_in_order_each_in_its_folder(tmp_path: Path) -> None:
    results = run_trials(_trials(tmp_path), square)
    assert [r["value"] for r in results] == [4, 9]
    assert json.loads((tmp_path / "t1" / "result.json").read_text())["value"] == 9


def test_sequential_needs_no_ray(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _no_ray(monkeypatch)
    assert [r["value"] for r in run_trials(_trials(tmp_path), square)] == [4, 9]


def test_trials_need_their_own_folders(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="own name and output folder"):
        run_trials([Trial("a", tmp_path), Trial("b", tmp_path)], square)


def test_ray_missing_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _no_ray(monkeypatch)
    for address in (LOCAL, "10.0.0.1:6379"):
        with pytest.raises(TrialError) as info:
            run_trials(_trials(tmp_path), square, address)
        assert "pip install autonav[ray]" in str(info.value) and "\n" not in str(info.value)


def _compare_module(monkeypatch: pytest.MonkeyPatch):
    """The runner behind benchmarks/evidence/compare.py (the tests import no benchmark script)."""
    from autonav.bench import compare

    return compare


def test_compare_ray_without_ray(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    compare = _compare_module(monkeypatch)
    _no_ray(monkeypatch)
    assert compare.main(["--ray", "--out", str(tmp_path / "cmp")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("compare: error:") and "pip install autonav[ray]" in err and "\n" not in err
    assert not (tmp_path / "cmp").exists()  # stopped before any work


def test_unreachable_address_names_it() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(TrialError) as info:
        check_reachable(f"127.0.0.1:{port}", timeout=2)
    assert f"127.0.0.1:{port}" in str(info.value) and "\n" not in str(info.value)
    check_reachable("auto")  # resolved by Ray itself: nothing to probe


def test_compare_unreachable_address(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray", reason="Ray not installed (pip install autonav[ray]); Ray tests skipped")
    compare = _compare_module(monkeypatch)
    assert compare.main(["--ray", "127.0.0.1:1", "--out", str(tmp_path / "cmp")]) == 2
    err = capsys.readouterr().err.strip()
    assert "127.0.0.1:1" in err and "\n" not in err
    assert not (tmp_path / "cmp").exists()


# -- with Ray installed ---------------------------------------------------------------------------------

def test_ray_local_started_and_shut_down(tmp_path: Path) -> None:
    """No Ray running: ``"local"`` starts one sized to this machine for the trials, then shuts it down."""
    ray = pytest.importorskip("ray", reason="Ray not installed (pip install autonav[ray]); Ray tests skipped")
    # The module's shared Ray (``ray_local``) is created by the tests after this one; anything left running
    # would make run_trials join it instead, so the precondition "no Ray running" is made true here.
    ray.shutdown()
    assert not ray.is_initialized()
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    assert [r["value"] for r in run_trials(_trials(tmp_path), square, LOCAL)] == [4, 9]
    assert not ray.is_initialized()


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray", reason="Ray not installed (pip install autonav[ray]); Ray tests skipped")
    # This module is imported from tests/ (not a package): Ray's workers receive its functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_same_results_as_sequential(tmp_path: Path, ray_local) -> None:
    sequential = run_trials(_trials(tmp_path / "seq"), square)
    on_ray = run_trials(_trials(tmp_path / "ray"), square, LOCAL)
    assert on_ray == sequential
    assert ray_local.is_initialized()  # a Ray started by the caller is left running
    assert json.loads((tmp_path / "ray" / "t0" / "result.json").read_text())["value"] == 4


def test_ray_retries_a_dead_worker(tmp_path: Path, ray_local) -> None:
    trials = _trials(tmp_path, die=True)
    results = run_trials(trials, dies_once, LOCAL, max_retries=2)
    assert [r["value"] for r in results] == [4, 9]
    assert all((t.out / "died").exists() for t in trials)  # each first attempt did die


def test_ray_worker_dying_every_time_is_an_error(tmp_path: Path, ray_local) -> None:
    trials = _trials(tmp_path, die=True)
    with pytest.raises(TrialError, match="worker died 1 time"):
        run_trials(trials[:1], dies_once, LOCAL, max_retries=0)


def test_ray_trial_exception_propagates(tmp_path: Path, ray_local) -> None:
    with pytest.raises(AutonavError, match="t0: bad input"):
        run_trials(_trials(tmp_path), fails, LOCAL)
