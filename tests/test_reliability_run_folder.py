"""Run folders (issue 15, items 1-3 and 12): one run per folder, --resume only into a folder of its own kind,
and refusals that say what differs and which file is wrong."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from autonav.cli import main
from autonav.config import ABSENT, first_difference, to_dict
from autonav.errors import RunFolderError
from autonav.experiment import ExperimentConfig, config_difference, load_experiment_config
from autonav.search_space import Architecture, baseline_architecture, save_architecture
from autonav.utils.run_folder import KIND_NAME, LOCK_NAME, claim_run_folder, folder_kind, is_empty
from stand_ins import TINY_SEARCH, one_line_error

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
HOLD = """
import sys, time
from autonav.utils.run_folder import claim_run_folder
with claim_run_folder(sys.argv[1], sys.argv[2]):
    print("held", flush=True)
    time.sleep(600)
"""


@pytest.fixture()
def tiny(tmp_path: Path) -> dict[str, Path]:
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY_SEARCH))
    arch = tmp_path / "arch.json"
    save_architecture(baseline_architecture(4, 32), arch, feature_dim=32)
    return {"config": config, "arch": arch}


def saved_config(folder: Path, config: Path) -> None:
    """A folder's config.yaml exactly as a run writes it."""
    folder.mkdir(parents=True, exist_ok=True)
    plain = json.loads(json.dumps(to_dict(load_experiment_config(config))))
    (folder / "config.yaml").write_text(yaml.safe_dump(plain, sort_keys=False))


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# -- item 1: the lock ----------------------------------------------------------------------------------------


def hold(folder: Path, kind: str) -> subprocess.Popen[str]:
    """A real second process that claims ``folder`` and keeps it."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), kind], stdout=subprocess.PIPE, text=True,
                            env=ENV, cwd=ROOT)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.slow
@pytest.mark.parametrize("command", ["search", "retrain"])
def test_a_second_run_on_a_held_folder_exits_at_once_naming_folder_and_pid(tmp_path, tiny, command) -> None:
    out = tmp_path / "run"
    holder = hold(out, "search" if command == "search" else "retrain")
    try:
        argv = ["search", "--config", str(tiny["config"])] if command == "search" else \
            ["retrain", "--arch", str(tiny["arch"]), "--config", str(tiny["config"])]
        second = subprocess.run([sys.executable, "-m", "autonav.cli", *argv, "--out", str(out), "--resume"],
                                capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)
    finally:
        holder.kill()
        holder.wait()
    err = second.stderr.strip()
    assert second.returncode == 2, second.stderr[-2000:]
    assert len(err.splitlines()) == 1 and str(out) in err and f"PID {holder.pid}" in err, err
    assert not (out / "config.yaml").exists(), "the refused run wrote into the folder"


def test_the_lock_of_a_killed_run_does_not_block_the_next(tmp_path) -> None:
    out = tmp_path / "run"
    holder = hold(out, "search")
    with pytest.raises(RunFolderError, match=f"PID {holder.pid}"):
        with claim_run_folder(out, "search"):
            pass
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (out / LOCK_NAME).read_text().strip() == str(holder.pid)  # the stale lock file is still there
    with claim_run_folder(out, "search"):
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())


def test_a_start_that_writes_nothing_leaves_no_trace(tmp_path) -> None:
    out = tmp_path / "new"
    with pytest.raises(RuntimeError):
        with claim_run_folder(out, "search"):
            assert json.loads((out / KIND_NAME).read_text())["kind"] == "search"
            raise RuntimeError("refused before the first file")
    assert not out.exists()
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "todo.txt").write_text("mine")
    with pytest.raises(RunFolderError):
        with claim_run_folder(foreign, "search"):
            pass
    assert sorted(p.name for p in foreign.iterdir()) == ["todo.txt"]
    with pytest.raises(RunFolderError, match="exists and is not a folder"):
        with claim_run_folder(foreign / "todo.txt", "search"):
            pass


# -- item 2: run kinds -----------------------------------------------------------------------------------------


def test_search_resume_into_a_retrain_folder_with_the_same_config_is_refused(tmp_path, tiny, capsys) -> None:
    out = tmp_path / "retrain"
    saved_config(out, tiny["config"])  # a retrain folder from before run_kind.json: config.yaml + run.json
    (out / "run.json").write_text(json.dumps({"arch_string": "S:c7-c3-c3-c3", "blind": False}))
    save_architecture(baseline_architecture(4, 32), out / "architecture.json")
    before = snapshot(out)
    assert main(["search", "--config", str(tiny["config"]), "--out", str(out), "--resume"]) == 2
    assert "holds a retrain run, not a search run" in one_line_error(capsys)
    assert snapshot(out) == before


def test_search_resume_into_a_folder_that_is_no_run_is_refused(tmp_path, tiny, capsys) -> None:
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.png").write_bytes(b"\x89PNG")
    assert main(["search", "--config", str(tiny["config"]), "--out", str(out), "--resume"]) == 2
    assert f"{out}: folder is not empty and holds no autonav run" in one_line_error(capsys)
    assert sorted(p.name for p in out.iterdir()) == ["holiday.png"]


def test_retrain_resume_into_a_search_folder_is_refused_without_citing_run_json(tmp_path, tiny, capsys) -> None:
    out = tmp_path / "search"
    saved_config(out, tiny["config"])  # a search folder from before run_kind.json: config.yaml + stage1/
    (out / "stage1").mkdir()
    assert main(["retrain", "--arch", str(tiny["arch"]), "--config", str(tiny["config"]), "--out", str(out),
                 "--resume"]) == 2
    err = one_line_error(capsys)
    assert "holds a search run, not a retrain run" in err and "run.json" not in err
    assert not (out / "run.json").exists()


def test_the_gru_and_topological_retrains_are_different_kinds(tmp_path, tiny, capsys) -> None:
    out = tmp_path / "topo"
    out.mkdir()
    (out / KIND_NAME).write_text(json.dumps({"kind": "retrain-topological"}))
    (out / "aux").mkdir()
    assert main(["retrain", "--arch", str(tiny["arch"]), "--config", str(tiny["config"]), "--out", str(out),
                 "--resume"]) == 2
    assert "holds a retrain-topological run, not a retrain run" in one_line_error(capsys)


def test_folder_kinds_from_the_record_and_from_older_folders(tmp_path) -> None:
    assert folder_kind(tmp_path / "missing") is None and is_empty(tmp_path / "missing")
    search = tmp_path / "finished-search"
    search.mkdir()
    (search / "architecture.json").write_text("{}")
    (search / "search_summary.json").write_text("{}")
    topo = tmp_path / "topo"
    topo.mkdir()
    (topo / "config.yaml").write_text("{}")
    (topo / "run.json").write_text(json.dumps({"agent": "topological"}))
    assert folder_kind(search) == "search" and folder_kind(topo) == "retrain-topological"
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / KIND_NAME).write_text("[1, 2]")
    with pytest.raises(RunFolderError, match=f"{KIND_NAME}: not a run-kind record"):
        folder_kind(bad)


# -- item 3: which key differs -----------------------------------------------------------------------------------


def test_a_resume_with_another_config_names_the_first_differing_key(tmp_path, tiny, capsys) -> None:
    out = tmp_path / "run"
    saved_config(out, tiny["config"])
    (out / KIND_NAME).write_text(json.dumps({"kind": "search"}))
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({**TINY_SEARCH, "demos": {**TINY_SEARCH["demos"], "max_steps": 61}}))
    assert main(["search", "--config", str(other), "--out", str(out), "--resume"]) == 2
    err = one_line_error(capsys)
    assert "started with another config (demos.max_steps: 60 there, 61 now)" in err


def test_first_difference() -> None:
    assert first_difference({"a": 1, "b": {"c": [1, 2]}}, {"a": 1, "b": {"c": [1, 2]}}) is None
    assert first_difference({"a": 1, "b": {"c": [1, 2]}}, {"a": 1, "b": {"c": [1, 3]}}) == ("b.c[1]", 2, 3)
    assert first_difference({"a": [1]}, {"a": [1, 2]}) == ("a", [1], [1, 2])
    assert first_difference({"a": 1}, {"a": 1, "z": {"y": 0}}) == ("z", ABSENT, {"y": 0})
    assert repr(first_difference({"a": 1, "b": 2}, {"a": 1})[2]) == "<absent>"


def test_an_older_folder_without_a_new_field_still_matches() -> None:
    config = ExperimentConfig()
    saved = json.loads(json.dumps(to_dict(config)))
    del saved["demos"]["action_noise"]  # as if the field had been added after the folder was made
    assert config_difference(saved, config) is None
    saved["search"]["iterations"] = 7
    assert config_difference(saved, config) == ("search.iterations", 7, 400)


# -- item 12: the in_channels refusal names the architecture file ---------------------------------------------------


def test_retrain_refusal_of_the_input_channels_names_the_architecture_file(tmp_path, tiny, capsys) -> None:
    rgb = tmp_path / "rgb_only.json"
    save_architecture(Architecture("S", ("conv7x7", "conv3x3", "conv3x3", "conv3x3"), 3, 32), rgb)
    out = tmp_path / "run"
    assert main(["retrain", "--arch", str(rgb), "--config", str(tiny["config"]), "--out", str(out)]) == 2
    err = one_line_error(capsys)
    assert f"{rgb}: in_channels: retraining uses RGB-D input (4 channels)" in err
    assert not out.exists()
