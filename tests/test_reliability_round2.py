"""The second round of bad input and faults (issue 28, item 5): each defect's one-line reproduction, now refused
in one line (exit status 2, no traceback) or handled. Items 4 (DAgger shards) are in test_dagger.py; items 8
and 14 (episode files, metrics) belong to the episode tests."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from autonav.cli import main
from autonav.config import SEED_MAX, from_dict
from autonav.errors import CheckpointError, ConfigError, OutputError, TrainingError
from autonav.experiment import ExperimentConfig
from autonav.search_space import architecture_to_dict, baseline_architecture, save_architecture
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.outputs import check_output_file, check_output_folder
from autonav.utils.training import TrainingLoop
from stand_ins import TINY_SEARCH, one_line_error, save_tiny_agent

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.fixture()
def tiny(tmp_path: Path) -> dict[str, Path]:
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY_SEARCH))
    arch = tmp_path / "arch.json"
    save_architecture(baseline_architecture(4, 32), arch, feature_dim=32)
    return {"config": config, "arch": arch, "agent": save_tiny_agent(tmp_path / "agent.pt")}


def eval_argv(agent: Path, out: Path, *extra: str, episodes: int = 2) -> list[str]:
    return ["eval", "--checkpoint", str(agent), "--out", str(out), "--episodes", str(episodes), "--split", "val",
            "--no-progress", *extra]


# -- 1: an --out that is not a regular file is refused, never replaced ------------------------------------------


def test_export_refuses_a_fifo_or_a_symlink_and_leaves_it(tmp_path, capsys) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    target = tmp_path / "real.json"
    target.write_text("mine")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    for out, message in ((fifo, "is not a regular file"), (link, "is a symbolic link")):
        assert main(["export", "--baseline", "--out", str(out)]) == 2
        assert f"--out {out}: {message}" in one_line_error(capsys)
    assert fifo.is_fifo() and link.is_symlink() and target.read_text() == "mine"


def test_a_device_is_refused_before_anything_is_written() -> None:
    with pytest.raises(OutputError, match="/dev/null: is not a regular file"):
        check_output_file("/dev/null")  # checked, never written: this test runs as root on CI too
    assert Path("/dev/null").is_char_device()


# -- 2 and 11: unwritable, misplaced outputs are refused before any work -------------------------------------------


@pytest.fixture()
def read_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder this process may not write (simulated: the tests run as root, who may write anything)."""
    folder = tmp_path / "ro"
    folder.mkdir()
    real = os.access
    monkeypatch.setattr("autonav.utils.outputs.os.access",
                        lambda p, mode: False if Path(p) == folder else real(p, mode))
    return folder


def test_a_read_only_out_is_one_line_before_any_work(tiny, read_only, capsys) -> None:
    commands = [
        ["export", "--baseline", "--out", str(read_only / "a.json")],
        eval_argv(tiny["agent"], read_only / "r.json"),
        ["demo", "--out", str(read_only / "demo")],
        ["retrain", "--arch", str(tiny["arch"]), "--config", str(tiny["config"]), "--out", str(read_only / "run")],
        ["search", "--config", str(tiny["config"]), "--out", str(read_only)],
    ]
    for argv in commands:
        assert main(argv) == 2, argv
        assert f"folder {read_only} is not writable" in one_line_error(capsys)
    assert list(read_only.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write a read-only folder")
def test_a_really_read_only_folder_is_refused(tmp_path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    with pytest.raises(OutputError, match="is not writable"):
        check_output_folder(folder / "run")


def test_eval_demo_and_data_dir_paths_are_checked_first(tiny, tmp_path, capsys) -> None:
    (tmp_path / "dir.json").mkdir()
    plain = tmp_path / "plain"
    plain.write_text("a file")
    cases = [
        (eval_argv(tiny["agent"], tmp_path / "dir.json"), "is a folder; expected a file name"),
        (eval_argv(tiny["agent"], plain / "r.json"), f"{plain} is a file, so nothing can be written under it"),
        (["demo", "--out", str(plain)], "exists and is not a folder"),
        (["retrain", "--arch", str(tiny["arch"]), "--config", str(tiny["config"]), "--out", str(tmp_path / "run"),
          "--data-dir", str(plain)], f"--data-dir {plain}: exists and is not a folder"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in one_line_error(capsys)
    assert not list(tmp_path.glob("*.png")) and not (tmp_path / "run").exists()


# -- 3, 9 and 18: config values ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("tree", "message"),
    [
        ({"auxiliary": {"lr": math.inf}}, "auxiliary.lr: expected a finite number, got inf"),
        ({"retrain": {"bc": {"lr": math.inf}}}, "retrain.bc.lr: expected a finite number, got inf"),
        ({"retrain": {"bc": {"lr": math.nan}}}, "retrain.bc.lr: expected a finite number, got nan"),
        ({"retrain": {"bc": {"weight_decay": 1e308}}}, "retrain.bc.weight_decay: expected at most 1,000,000,000"),
        ({"retrain": {"bc": {"iterations": 10**30}}}, "retrain.bc.iterations: expected at most 1,000,000,000"),
        ({"auxiliary": {"lr": 10**400}}, "auxiliary.lr: expected a finite number"),
        ({"retrain": {"bc": {7: 1, "zzz": 1}}}, "retrain.bc.7: unknown key"),
        ({"seed": 2**70}, f"seed: expected an int in [0, {SEED_MAX}]"),
        ({"seed": -1}, f"seed: expected an int in [0, {SEED_MAX}]"),
        ({"demos": {"bands": ["easy", "extreme"]}}, "demos.bands[1]: unknown difficulty band 'extreme'"),
        ({"retrain": {"validation": {"bands": ["zz"]}}}, "retrain.validation.bands[0]: unknown difficulty band"),
    ],
    ids=["aux-lr-inf", "bc-lr-inf", "bc-lr-nan", "weight-decay-1e308", "iterations-1e30", "int-past-float",
         "mixed-keys", "seed-huge", "seed-negative", "demo-band", "validation-band"],
)
def test_config_values_out_of_any_sane_range_are_refused(tree, message) -> None:
    with pytest.raises(ConfigError) as err:
        from_dict(ExperimentConfig, tree)
    assert message in str(err.value)


def test_a_band_error_names_the_file_and_the_key(tmp_path, capsys) -> None:
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump({**TINY_SEARCH, "demos": {**TINY_SEARCH["demos"], "bands": ["extreme"]}}))
    assert main(["search", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert f"{config}: demos.bands[0]: unknown difficulty band 'extreme'" in one_line_error(capsys)


def test_a_non_finite_loss_stops_the_stage_without_saving(tmp_path) -> None:
    loop = TrainingLoop("encoder", tmp_path / "stage" / "checkpoint.pt", 10, log_every=1, checkpoint_every=2,
                        progress=False, desc="aux")
    losses = iter([1.0, 0.5, 0.4, math.nan])
    with pytest.raises(TrainingError, match=r"aux: loss is nan at iteration 4, training diverged and the stage "
                                            r"is not marked done"):
        loop.run(lambda: {"loss": next(losses)}, lambda: {"weights": torch.ones(1)})
    state = load_checkpoint(tmp_path / "stage" / "checkpoint.pt")
    assert state["iteration"] == 2 and loop.iteration == 3  # the diverged step is neither counted nor saved


def test_an_encoder_space_that_contradicts_the_architecture_is_refused(tiny, tmp_path, capsys) -> None:
    config = tmp_path / "l.yaml"
    config.write_text(yaml.safe_dump({**TINY_SEARCH, "encoder": {"space": "L", "feature_dim": 32}}))
    assert main(["retrain", "--arch", str(tiny["arch"]), "--config", str(config), "--out", str(tmp_path / "run")]) == 2
    assert f"{config}: encoder.space: 'L' contradicts {tiny['arch']}, an architecture of space S" in \
        one_line_error(capsys)
    assert not (tmp_path / "run").exists()


# -- 5 and 6: seeds, workers, threads -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["search", "--config", "{config}", "--out", "{tmp}/o", "--seed", "-1"],
        ["retrain", "--arch", "{arch}", "--config", "{config}", "--out", "{tmp}/o", "--seed", str(2**70)],
        ["eval", "--checkpoint", "{agent}", "--out", "{tmp}/r.json", "--episode-seed", "-1"],
        ["eval", "--checkpoint", "{agent}", "--out", "{tmp}/r.json", "--seed", "x"],
        ["demo", "--out", "{tmp}/d", "--seed", "-5"],
        ["--threads", "100000", "export", "--check", "{arch}"],
    ],
    ids=["search-seed", "retrain-seed", "eval-episode-seed", "eval-seed", "demo-seed", "threads"],
)
def test_seed_and_thread_flags_out_of_range_are_one_line(tiny, tmp_path, capsys, argv) -> None:
    values = {"config": tiny["config"], "arch": tiny["arch"], "agent": tiny["agent"], "tmp": tmp_path}
    with pytest.raises(SystemExit) as stop:
        main([a.format(**{k: str(v) for k, v in values.items()}) for a in argv])
    assert stop.value.code == 2
    err = one_line_error(capsys)
    assert f"expected an integer seed in [0, {SEED_MAX}]" in err or "--threads: expected an integer in [1, " in err


def test_eval_workers_are_capped_at_the_cores(tiny, tmp_path, capsys) -> None:
    from autonav.utils.threads import available_cores

    out = tmp_path / "r.json"
    assert main(eval_argv(tiny["agent"], out, "--workers", "1000", "--maps", "0", episodes=1)) == 0
    assert json.loads(out.read_text())["workers"] == min(1000, available_cores())


# -- 7: agent.pt edits --------------------------------------------------------------------------------------------


def test_agent_shapes_are_checked_before_allocation_and_nan_weights_refused(tiny, tmp_path, capsys) -> None:
    state = load_checkpoint(tiny["agent"])
    state["hidden_size"] = 10**7  # 10^7 x 10^7 GRU weights if allocated
    save_checkpoint(tmp_path / "huge.pt", state)
    assert main(eval_argv(tmp_path / "huge.pt", tmp_path / "r.json", "--workers", "0")) == 2
    assert "policy weights do not match" in one_line_error(capsys)
    state = load_checkpoint(tiny["agent"])
    name = next(iter(state["policy"]))
    state["policy"][name] = torch.full_like(state["policy"][name], math.nan)
    save_checkpoint(tmp_path / "nan.pt", state)
    assert main(eval_argv(tmp_path / "nan.pt", tmp_path / "r.json", "--workers", "0")) == 2
    assert f"policy weights hold NaN or inf ({name})" in one_line_error(capsys)


# -- 10: damaged records of a run folder on --resume ------------------------------------------------------------------


@pytest.mark.parametrize(("name", "content", "message"),
                         [("config.yaml", b"seed: \xff\xfe\n", "config.yaml: not UTF-8 text"),
                          ("run.json", b"{not json", "run.json: not valid JSON")], ids=["config", "run-json"])
def test_a_damaged_record_on_resume_is_one_line(tiny, tmp_path, capsys, name, content, message) -> None:
    out = tmp_path / "run"
    argv = ["retrain", "--arch", str(tiny["arch"]), "--config", str(tiny["config"]), "--out", str(out),
            "--stages", "aux", "--no-progress"]
    out.mkdir()
    (out / "run_kind.json").write_text(json.dumps({"kind": "retrain"}))
    from autonav.config import to_dict
    from autonav.experiment import load_experiment_config

    (out / "config.yaml").write_text(yaml.safe_dump(json.loads(json.dumps(to_dict(load_experiment_config(
        tiny["config"])))), sort_keys=False))
    (out / "run.json").write_text("{}")
    (out / name).write_bytes(content)
    assert main([*argv, "--resume"]) == 2
    err = one_line_error(capsys)
    assert message in err and "restore the file or choose another --out" in err


# -- 12 and 17: a full disk, a torn checkpoint ------------------------------------------------------------------------


@pytest.mark.slow
def test_a_full_disk_names_the_file(tmp_path) -> None:
    out, big = tmp_path / "arch.json", tmp_path / "big.pt"
    code = ("import resource, sys, torch\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))\n"  # as `ulimit -f 1`: writes past 1000 B fail
            "from autonav.cli import main\n"
            "from autonav.errors import OutputError\n"
            "from autonav.utils.checkpoint import save_checkpoint\n"
            f"print('rc', main(['export', '--baseline', '--out', {str(out)!r}]), file=sys.stderr)\n"
            "try:\n"
            f"    save_checkpoint({str(big)!r}, {{'w': torch.zeros(100_000)}})\n"
            "except OutputError as err:\n"
            "    print('checkpoint:', err, file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT,
                          timeout=120)
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    assert f"autonav export: error: disk full while writing {out}" in done.stderr and "rc 2" in done.stderr
    assert f"checkpoint: disk full while writing {big}" in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no temp file left behind


def test_a_torn_checkpoint_says_which_file_to_delete(tmp_path) -> None:
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"w": torch.zeros(1000)})
    path.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(CheckpointError, match=f"{path}: not a readable autonav checkpoint .*delete that file and "
                                              "run again with --resume, which redoes what it held"):
        load_checkpoint(path)


# -- 13: export --check recomputes ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(params=math.nan), "params: the file states nan, recomputed from space and ops: "),
        (lambda d: d["layers"][1].update(out_channels=999), "layers[1].out_channels: the file states 999"),
        (lambda d: d.update(complexity="big"), "complexity: the file states 'big'"),
        (lambda d: d["complexity"]["encoder"].update(macs=1), "complexity.encoder.macs: the file states 1"),
    ],
    ids=["nan-params", "layer-channels", "complexity-string", "encoder-macs"],
)
def test_export_check_recomputes_the_stated_counts(tmp_path, capsys, edit, message) -> None:
    document = architecture_to_dict(baseline_architecture(4, 32), feature_dim=32)
    edit(document)
    path = tmp_path / "a.json"
    path.write_text(json.dumps(document))
    assert main(["export", "--check", str(path)]) == 2
    assert f"{path}: {message}" in one_line_error(capsys)


def test_export_check_still_passes_a_true_file(tmp_path, capsys) -> None:
    path = tmp_path / "a.json"
    save_architecture(baseline_architecture(4, 32), path, feature_dim=32)
    assert main(["export", "--check", str(path)]) == 0
    assert f"{path}: ok" in capsys.readouterr().out


# -- 16: aux/checkpoint.pt holds no unseeded global RNG state -----------------------------------------------------------


def test_the_stage1_checkpoint_keeps_only_the_streams_it_draws_from() -> None:
    from autonav.auxiliary.trainer import _rng_state, _set_rng_state

    generator = torch.Generator().manual_seed(1)
    state = _rng_state(generator)
    assert set(state) == {"torch", "generator"}
    _set_rng_state({**state, "numpy": {}, "python": ()}, generator)  # an older checkpoint's extra keys are ignored


@pytest.mark.slow
def test_two_identical_aux_runs_are_the_same_file_by_file(tmp_path, tiny) -> None:
    runs = [tmp_path / "a", tmp_path / "b"]
    for out in runs:
        assert main(["retrain", "--arch", str(tiny["arch"]), "--config", str(tiny["config"]), "--out", str(out),
                     "--stages", "aux", "--no-progress", "--data-dir", str(tmp_path / "data")]) == 0
    done = subprocess.run([sys.executable, "benchmarks/tools/compare_run_folders.py", *map(str, runs), "aux/checkpoint.pt",
                           "aux/encoder.pt"], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=120)
    assert done.returncode == 0 and "same results" in done.stdout, done.stdout + done.stderr
    assert all((out / "aux" / "checkpoint.pt").is_file() for out in runs)
