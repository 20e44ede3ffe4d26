"""`autonav search` end to end on a tiny config: files, errors, kill-and-resume equivalence."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from autonav.cli import main
from autonav.experiment import load_experiment_config
from stand_ins import TINY_SEARCH

ROOT = Path(__file__).resolve().parents[1]

TINY = {
    **TINY_SEARCH,
    "search": {"iterations": 8, "warmup_iterations": 2, "chunk_len": 8, "lanes": 2, "hidden_size": 16,
               "checkpoint_every": 2, "log_every": 2, "eval_random_archs": 3},
}


def write_config(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def test_every_named_search_config_is_valid() -> None:
    names = sorted(p.name for p in (ROOT / "searches").glob("*.yaml"))
    assert {"quick.yaml", "pointnav-s.yaml", "pointnav-l.yaml", "paper-s.yaml"} <= set(names)
    for name in names:
        load_experiment_config(ROOT / "searches" / name)


def test_a_search_folder_ignores_the_retrain_section_but_not_search_keys() -> None:
    from autonav.config import from_dict
    from autonav.experiment import ExperimentConfig
    from autonav.search.pipeline import search_config_difference

    saved = {**TINY, "retrain": {"bc": {"iterations": 5}}}
    resized = from_dict(ExperimentConfig, {**TINY, "retrain": {"bc": {"iterations": 4000}, "temperature": 0.5}})
    assert search_config_difference(saved, resized) is None  # a retrain resized after the search ran
    changed = from_dict(ExperimentConfig, {**TINY, "search": {**TINY["search"], "iterations": 9}})
    assert search_config_difference(saved, changed) == ("search.iterations", 8, 9)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"search": {"iterationz": 3}}, "search.iterationz: unknown key"),
        ({"auxiliary": {"lr": "fast"}}, "auxiliary.lr: expected float"),
        ({"encoder": {"space": "Q"}}, "encoder.space: expected one of"),
        ({"demos": {"val_fraction": 1.5}}, "val_fraction"),
    ],
)
def test_config_errors_are_one_line_and_name_the_key(tmp_path, capsys, change, message) -> None:
    cfg = write_config(tmp_path / "bad.yaml", change)
    code = main(["search", "--config", str(cfg), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_missing_config_file_is_reported(tmp_path, capsys) -> None:
    code = main(["search", "--config", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "out")])
    assert code == 2 and "config file not found" in capsys.readouterr().err


def _search_cmd(config: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "autonav.cli", "search", "--config", str(config), "--out", str(out),
            "--no-progress", *extra]


@pytest.mark.slow
def test_search_end_to_end_then_kill_and_resume(tmp_path) -> None:
    config = write_config(tmp_path / "tiny.yaml", TINY)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    # Uninterrupted reference run.
    full = tmp_path / "full"
    done = subprocess.run(_search_cmd(config, full), capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "derived architecture  S:" in done.stdout
    for name in ("architecture.json", "beta_history.png", "search_summary.json", "stage2/beta_history.json",
                 "stage1/encoder.pt", "data/demos/index.json"):
        assert (full / name).is_file(), name
    record = json.loads((full / "architecture.json").read_text())
    assert record["space"] == "S" and len(record["ops"]) == 4 and record["beta"] is not None
    assert main(["export", "--check", str(full / "architecture.json")]) == 0

    # A fresh search refuses a folder that holds one; --resume of a finished one changes nothing.
    again = subprocess.run(_search_cmd(config, full), capture_output=True, text=True, env=env, timeout=600)
    assert again.returncode == 2 and "--resume" in again.stderr

    # SIGKILL in the middle of Stage 2, then resume: the same architecture and the same beta.
    killed = tmp_path / "killed"
    proc = subprocess.Popen(_search_cmd(config, killed), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 600
    while not (killed / "stage2" / "checkpoint.pt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "architecture.json").exists(), "the kill came after the search had finished"
    resumed = subprocess.run(_search_cmd(config, killed, "--resume"), capture_output=True, text=True, env=env,
                             timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    a = json.loads((full / "architecture.json").read_text())
    b = json.loads((killed / "architecture.json").read_text())
    assert a["ops"] == b["ops"]
    assert a["beta"] == b["beta"]
