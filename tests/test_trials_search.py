"""Trials beyond one compare: repeated searches (benchmarks/evidence/repeat_search.py), compare's random-architecture
rows as trials, and a Ray worker killed mid-trial resuming from its checkpoints (benchmarks/tools/ray_fault.py)."""

from __future__ import annotations

import functools
import importlib
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path
from types import ModuleType

import pytest
import yaml

from autonav.errors import AutonavError
from autonav.utils.trials import LOCAL, Trial, run_trials
from stand_ins import TINY_SEARCH

pytestmark = pytest.mark.slow  # Ray trials of whole searches: skipped by scripts/test.sh --fast

RAY_SKIP = "Ray not installed (pip install autonav[ray]); Ray tests skipped"

OPS = {0: ["c3", "c5", "c3", "c1"], 1: ["c3", "c5", "c7", "c1"], 2: ["c3", "p3", "c7", "c1"],
       3: ["c5", "c5", "c7", "c1"]}
"""The α* each seed's stand-in search derives: layers 0 and 3 unanimous over seeds 0-2, 1 and 2 two of three."""


def _load(name: str, monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """The :mod:`autonav.bench` module behind a benchmark script (the tests import no benchmark script)."""
    return importlib.import_module(f"autonav.bench.{name}")


def _config(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY_SEARCH))
    return path


def fake_search(config, out, resume: bool = False, progress: bool = True) -> None:  # noqa: ANN001
    """Stands in for run_search: records the call (the seed, the process) in the seed folder and beside it."""
    assert resume, "repeat_search must resume the folder"
    out = Path(out)
    (out / "fake_search.json").write_text(json.dumps({"seed": config.seed, "pid": os.getpid()}))
    with (out.parent / "searched.log").open("a") as f:
        f.write(f"{config.seed}\n")


def fake_evaluate(run: Path, num_random: int) -> dict:
    """Stands in for search_evidence.evaluate_run, with the keys the table reads."""
    seed = json.loads((run / "fake_search.json").read_text())["seed"]
    ops = OPS[seed]
    return {"run": str(run), "seed": seed, "arch": "S:" + "-".join(ops), "ops": ops, "probs": [[0.5, 0.5]] * 4,
            "baseline_val_bc_loss": 1.2, "derived_val_bc_loss": 1.0 + seed / 100, "random_median_val_bc_loss": 1.1,
            "rank": 1 + seed, "of": num_random + 1, "random_val_bc_losses": [1.1] * num_random, "random_archs": []}


def _searched(out: Path) -> list[int]:
    log = out / "searched.log"
    return [int(s) for s in log.read_text().split()] if log.is_file() else []


@pytest.fixture
def repeat(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    module = _load("repeat_search", monkeypatch)
    monkeypatch.setattr(module, "run_search", fake_search)
    monkeypatch.setattr(module, "evaluate_run", fake_evaluate)
    return module


def _repeat_argv(tmp_path: Path, out: Path, *seeds: int, extra: tuple[str, ...] = ()) -> list[str]:
    return ["--config", str(_config(tmp_path)), "--seeds", *map(str, seeds), "--random", "4", "--out", str(out),
            "--no-progress", *extra]


def one_line_error(capsys: pytest.CaptureFixture[str], prefix: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith(prefix) and "\n" not in err and "Traceback" not in err, err
    return err


# -- repeat_search: assembly and skips (no real search) ---------------------------------------------------

def test_repeat_table_from_the_seed_folders(tmp_path: Path, repeat: ModuleType) -> None:
    out = tmp_path / "rep"
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1, 2)) == 0
    assert _searched(out) == [0, 1, 2]
    table = (out / "table.md").read_text()
    assert "| 1 | `S:c3-c5-c7-c1` | 1.0100 | 1.1000 | 2 of 5 | 1.2000 |" in table
    assert "| 1 | c5 | c5 | p3 | 2 of 3 |" in table and "| 3 | c1 | c1 | c1 | 3 of 3 |" in table
    assert "All seeds agree on 2 of 4 layers" in table
    assert "seeds 0 and 1: 3 of 4 layers" in table and "seeds 0 and 2: 2 of 4 layers" in table
    results = json.loads((out / "results.json").read_text())
    assert [r["seed"] for r in results["runs"]] == [0, 1, 2] and results["agreement"]["modal_count"] == [3, 2, 2, 3]


def test_repeat_rerun_skips_finished_seeds(tmp_path: Path, repeat: ModuleType) -> None:
    out = tmp_path / "rep"
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1)) == 0
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1, 3)) == 0  # a seed more: only it is searched
    assert _searched(out) == [0, 1, 3]
    (out / "seed1" / repeat.EVIDENCE).unlink()  # seed 1's trial did not finish: rerun resumes it alone
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1, 3)) == 0
    assert _searched(out) == [0, 1, 3, 1]
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1, 3, extra=("--random", "6"))) == 0
    assert _searched(out) == [0, 1, 3, 1, 0, 1, 3]  # evidence made for another --random is redone
    assert "| 3 | `S:c5-c5-c7-c1` | 1.0300 | 1.1000 | 4 of 7 |" in (out / "table.md").read_text()


def test_repeat_failed_seed_is_a_one_line_error(tmp_path: Path, repeat: ModuleType, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    def refuses_seed_1(config, out, resume=False, progress=True):  # noqa: ANN001, ANN202
        if config.seed == 1:
            raise AutonavError(f"{out}: the search was started with another config")
        fake_search(config, out, resume, progress)

    monkeypatch.setattr(repeat, "run_search", refuses_seed_1)
    out = tmp_path / "rep"
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1)) == 2
    assert "another config" in one_line_error(capsys, "repeat_search: error:")
    assert not (out / "table.md").exists()


def test_repeat_bad_input_is_a_one_line_error(tmp_path: Path, repeat: ModuleType, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rep"
    assert repeat.main(["--config", str(tmp_path / "nope.yaml"), "--out", str(out)]) == 2
    assert "nope.yaml" in one_line_error(capsys, "repeat_search: error:")
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert repeat.main(_repeat_argv(tmp_path, out, 0, extra=("--ray",))) == 2
    assert "pip install autonav[ray]" in one_line_error(capsys, "repeat_search: error:")
    assert not out.exists()  # stopped before any work


def test_repeat_unreachable_address(tmp_path: Path, repeat: ModuleType, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray", reason=RAY_SKIP)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "rep"
    assert repeat.main(_repeat_argv(tmp_path, out, 0, extra=("--ray", f"127.0.0.1:{port}"))) == 2
    assert f"127.0.0.1:{port}" in one_line_error(capsys, "repeat_search: error:")
    assert not out.exists()


# -- compare.py: every row group is made of trials -------------------------------------------------------

def test_compare_random_rows_are_trials(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Each (entry, seed) is a trial, the random architectures' at their --random-seeds (what --ray runs)."""
    compare = _load("compare", monkeypatch)
    names: list[str] = []
    argv = ["--config", str(_config(tmp_path)), "--seeds", "2", "--random-seeds", "1", "--episodes", "2",
            "--workers", "0", "--no-progress", "--out", str(tmp_path / "cmp")]
    assert compare.main(argv, lambda trial: names.append(trial.name)) == 2  # nothing ran: no table to assemble
    assert "did not finish" in one_line_error(capsys, "compare: error:")
    assert names == ["data/seed0", "data/seed1", "baseline/seed0", "baseline/seed1", "random-S/seed0",
                     "random-L/seed0", "blind/seed0", "blind/seed1", "random-actions/seed0"]


# -- with Ray installed ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray", reason=RAY_SKIP)
    ray.shutdown()  # a Ray another module left running would have its own size
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # tests/ is no package: send by value
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_repeat_ray_runs_the_seeds_in_workers(tmp_path: Path, repeat: ModuleType, ray_local) -> None:
    out = tmp_path / "rep"
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1, extra=("--ray",))) == 0
    pids = {json.loads((out / f"seed{s}" / "fake_search.json").read_text())["pid"] for s in (0, 1)}
    assert os.getpid() not in pids  # the searches ran in Ray workers, not here
    assert sorted(_searched(out)) == [0, 1] and "| 1 | `S:c3-c5-c7-c1` |" in (out / "table.md").read_text()
    assert repeat.main(_repeat_argv(tmp_path, out, 0, 1, extra=("--ray",))) == 0
    assert sorted(_searched(out)) == [0, 1]  # the rerun on Ray skipped both


def counter(trial: Trial) -> dict:
    """Counts to ``steps``, one file per step (its checkpoint), skipping the steps written before; the first
    attempt may SIGKILL its own worker right after step ``self_kill_at``."""
    out, args = trial.out, trial.args
    for i in range(args["steps"]):
        step = out / f"step{i}"
        if step.exists():
            continue
        time.sleep(args["sleep"])
        step.write_text(str(os.getpid()))
        if i == args.get("self_kill_at") and not (out / "killed").exists():
            (out / "killed").write_text("1")
            os.kill(os.getpid(), signal.SIGKILL)
    result = {"pids": sorted({int((out / f"step{i}").read_text()) for i in range(args["steps"])})}
    (out / "result.json").write_text(json.dumps(result))
    return result


def test_ray_worker_killing_itself_after_a_checkpoint_resumes(tmp_path: Path, ray_local) -> None:
    trial = Trial("t0", tmp_path / "t0", {"steps": 4, "sleep": 0.05, "self_kill_at": 1})
    [result] = run_trials([trial], counter, LOCAL, max_retries=1)
    assert len(result["pids"]) == 2  # steps 0-1 by the killed worker, 2-3 by the retry: nothing redone
    assert json.loads((trial.out / "result.json").read_text()) == result


def test_ray_worker_killed_from_outside_resumes(tmp_path: Path, ray_local, monkeypatch: pytest.MonkeyPatch) -> None:
    """benchmarks/tools/ray_fault.py's watcher (autonav.bench.faults) on a stand-in trial: SIGKILL mid-trial, Ray retries, the trial resumes."""
    fault = _load("faults", monkeypatch)
    ray_local.cloudpickle.register_pickle_by_value(fault)
    attempts, trial = tmp_path / "attempts", Trial("t0", tmp_path / "t0", {"steps": 8, "sleep": 0.25})
    killer = fault.Killer([fault.Target("t0", trial.out, fault.pid_file(attempts, "t0"))], trigger="step1",
                          finished="result.json", kept=("step*",))
    killer.start()
    try:
        [result] = run_trials([trial], functools.partial(fault.recorded, attempts, counter), LOCAL, max_retries=2)
    finally:
        kill = killer.stop()
    assert kill is not None and kill.pid != os.getpid()
    assert fault.retries(attempts) == {"t0": 2}
    assert fault.attempt_pids(fault.pid_file(attempts, "t0"))[0] == kill.pid
    assert "step0" in kill.untouched(trial.out)  # checkpoints from before the kill were kept, not redone
    assert len(result["pids"]) == 2 and kill.pid in result["pids"]
