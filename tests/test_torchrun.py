"""`torchrun --nproc-per-node 2 autonav retrain ...` on a tiny config (redesign issue 14): the whole retrain
(aux, BC, DAgger, PPO) runs data-parallel on 2 gloo ranks, rank 0 alone writes, an interrupted stage
resumes under torchrun, and batches the world size does not split are one-line refusals before any work.

The ranks are real torchrun processes (``python -m torch.distributed.run --standalone``), as a user starts
them, at one thread each.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from autonav.retrain import load_agent
from autonav.search_space import baseline_architecture, save_architecture
from tests.test_retrain import TINY

pytestmark = pytest.mark.slow  # torchrun: skipped by scripts/test.sh --fast

ROOT = Path(__file__).resolve().parents[1]
CONFIG = {**TINY, "retrain": {**TINY["retrain"],
                              "ppo": {**TINY["retrain"]["ppo"], "num_minibatches": 1, "env_workers": 1}}}


def torchrun(*args: str, ranks: int = 2, timeout: float = 600, plain: bool = True) -> subprocess.CompletedProcess[str]:
    """``torchrun --standalone --nproc-per-node=RANKS -m autonav.cli ARGS``; ``plain=False``: the same through
    ``autonav-torchrun`` (:mod:`autonav.launch`)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "AUTONAV_THREADS": "1", "PYTHONPATH": str(ROOT)}
    options = ["--standalone", f"--nproc-per-node={ranks}"]
    command = ([sys.executable, "-m", "torch.distributed.run", *options, "-m", "autonav.cli", *args] if plain
               else [sys.executable, "-m", "autonav.launch", *options, *args])
    return subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("torchrun")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    arch = root / "baseline.json"
    save_architecture(baseline_architecture(4, 32), arch, feature_dim=32)
    return {"root": root, "config": config, "arch": arch}


def retrain_args(files: dict[str, Path], out: Path, *extra: str) -> list[str]:
    return ["retrain", "--arch", str(files["arch"]), "--config", str(files["config"]), "--out", str(out),
            "--no-progress", *extra]


@pytest.fixture(scope="module")
def trained(files: dict[str, Path]) -> Path:
    out = files["root"] / "run"
    done = torchrun(*retrain_args(files, out))
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("stages run") == 1, done.stdout  # one summary: rank 0's
    return out


def test_the_whole_retrain_runs_on_two_ranks(trained: Path) -> None:
    out = trained
    for name in ("config.yaml", "run.json", "architecture.json", "val_episodes.json.gz", "aux/encoder.pt",
                 "bc/agent.pt", "bc/validation.json", "dagger/agent.pt", "dagger/round_02/policy.pt",
                 "ppo/agent.pt", "ppo/validation.json", "agent.pt", "retrain_summary.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "retrain_summary.json").read_text())
    assert summary["stage_reached"] == "ppo"
    assert load_agent(out / "agent.pt").stage in ("ppo", "dagger")
    # rank 0 alone wrote: one TensorBoard event file per log folder, one DAgger round index with every shard
    for tb in ("aux/tb", "bc/tb", "dagger/tb", "ppo/tb"):
        assert len(list((out / tb).glob("events.out.tfevents.*"))) == 1, tb
    index = json.loads((out / "dagger" / "round_01" / "data" / "index.json").read_text())
    assert index["complete"] and all((out / "dagger" / "round_01" / "data" / s["file"]).is_file()
                                     for s in index["shards"])


def test_an_interrupted_stage_resumes_under_torchrun(trained: Path, files: dict[str, Path]) -> None:
    out = trained
    (out / "ppo" / "agent.pt").unlink()  # PPO's checkpoint is left: the stage reads as interrupted
    refused = torchrun(*retrain_args(files, out, "--stages", "ppo"))
    assert refused.returncode != 0 and refused.stderr.count("stage ppo was interrupted; pass --resume") == 1
    resumed = torchrun(*retrain_args(files, out, "--stages", "ppo", "--resume"))
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert (out / "ppo" / "agent.pt").is_file()
    again = torchrun(*retrain_args(files, out, "--resume"))  # everything complete: every stage skipped
    assert again.returncode == 0 and "skipped, complete: aux,bc,dagger,ppo" in again.stdout


@pytest.mark.parametrize(("section", "change", "field"), [
    ("ppo", {"num_envs": 3}, "retrain.ppo.num_envs = 3"),
    ("bc", {"lanes": 3}, "retrain.bc.lanes = 3"),
])
def test_batches_the_world_size_does_not_split_are_refused(files: dict[str, Path], section: str, change: dict,
                                                           field: str) -> None:
    bad = files["root"] / f"bad_{section}.yaml"
    retrain = {**CONFIG["retrain"], section: {**CONFIG["retrain"][section], **change}}
    bad.write_text(yaml.safe_dump({**CONFIG, "retrain": retrain}))
    out = files["root"] / f"refused_{section}"
    args = ("retrain", "--arch", str(files["arch"]), "--config", str(bad), "--out", str(out), "--no-progress")
    done = torchrun(*args)  # plain torchrun: rank 0's line once, then torchrun's own failure report
    assert done.returncode != 0
    lines = [line for line in done.stderr.splitlines() if line.startswith("autonav retrain: error:")]
    assert len(lines) == 1 and field in lines[0] and "world size 2" in lines[0], done.stderr[-2000:]
    assert not out.exists()  # refused before the folder was touched
    clean = torchrun(*args, plain=False)  # autonav-torchrun: that line alone, and autonav's exit status
    assert clean.returncode == 2 and clean.stderr.strip() == lines[0], clean.stderr[-2000:]


def test_the_search_runs_on_two_ranks(files: dict[str, Path]) -> None:
    """`torchrun ... autonav search`: frames, Stage 1 and Stage 2 data-parallel, α* exported by rank 0."""
    from tests.test_search_cli import TINY as TINY_SEARCH_RUN

    config = files["root"] / "search.yaml"
    config.write_text(yaml.safe_dump(TINY_SEARCH_RUN))
    out = files["root"] / "search"
    done = torchrun("search", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("derived architecture") == 1  # one summary: rank 0's
    for name in ("architecture.json", "search_summary.json", "stage1/encoder.pt", "stage2/checkpoint.pt"):
        assert (out / name).is_file(), name
    for tb in ("stage1/tb", "stage2/tb"):
        assert len(list((out / tb).glob("events.out.tfevents.*"))) == 1, tb


def test_a_search_whose_lanes_the_world_size_does_not_split_is_refused_at_once(files: dict[str, Path]) -> None:
    from tests.test_search_cli import TINY as TINY_SEARCH_RUN

    config = files["root"] / "bad_search.yaml"
    config.write_text(yaml.safe_dump({**TINY_SEARCH_RUN, "search": {**TINY_SEARCH_RUN["search"], "lanes": 3}}))
    out = files["root"] / "bad_search"
    done = torchrun("search", "--config", str(config), "--out", str(out), "--no-progress", plain=False)
    assert done.returncode == 2 and done.stderr.strip().startswith("autonav search: error: search.lanes = 3"), \
        done.stderr[-2000:]
    assert not out.exists()  # before the frames were collected


@pytest.mark.parametrize(("argv", "launcher", "command"), [
    (["--nproc-per-node", "2", "retrain", "--out", "x"], ["--nproc-per-node", "2"], ["retrain", "--out", "x"]),
    (["--standalone", "--nproc-per-node=2", "search"], ["--standalone", "--nproc-per-node=2"], ["search"]),
    (["--rdzv-id", "search", "search", "--seed", "1"], ["--rdzv-id", "search"], ["search", "--seed", "1"]),
])
def test_autonav_torchrun_splits_the_launcher_options_from_the_command(argv: list[str], launcher: list[str],
                                                                      command: list[str]) -> None:
    from autonav.launch import split_command

    assert split_command(argv) == (launcher, command)
    with pytest.raises(SystemExit, match="no autonav command"):
        split_command(["--nproc-per-node", "2"])


def test_a_preempted_torchrun_resumes_to_the_weights_of_an_uninterrupted_one(files: dict[str, Path]) -> None:
    """Stop a 2-rank run in the middle of BC as a scheduler preempting the job does (SIGTERM to torchrun, which
    ends both ranks), resume it with --resume under torchrun: the BC agent is bitwise the one an
    uninterrupted 2-rank run trains."""
    import signal
    import time

    import torch

    from autonav.utils.checkpoint import load_checkpoint

    retrain = CONFIG["retrain"]
    long_bc = {**CONFIG, "retrain": {**retrain, "validation": {**retrain["validation"], "every": 1000},
                                     "bc": {**retrain["bc"], "iterations": 400, "checkpoint_every": 25}}}
    config = files["root"] / "long_bc.yaml"
    config.write_text(yaml.safe_dump(long_bc))
    data, killed, straight = (files["root"] / name for name in ("long_bc_data", "long_bc_killed", "long_bc_straight"))

    def args(out: Path, *extra: str) -> list[str]:
        return ["retrain", "--arch", str(files["arch"]), "--config", str(config), "--out", str(out),
                "--data-dir", str(data), "--stages", "aux,bc", "--no-progress", *extra]

    done = torchrun(*args(straight))
    assert done.returncode == 0, done.stderr[-3000:]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "AUTONAV_THREADS": "1", "PYTHONPATH": str(ROOT)}
    run = subprocess.Popen([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2",
                            "-m", "autonav.cli", *args(killed)], cwd=ROOT, env=env, start_new_session=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoint = killed / "bc" / "checkpoint.pt"
    deadline = time.monotonic() + 300
    while not checkpoint.is_file() and run.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    run.send_signal(signal.SIGTERM)  # torchrun passes it to both ranks and waits for them
    run.wait(timeout=120)
    assert checkpoint.is_file() and not (killed / "bc" / "agent.pt").is_file(), "not killed in the middle of BC"
    resumed = torchrun(*args(killed, "--resume"))
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "skipped, complete: aux" in resumed.stdout
    want, got = (load_checkpoint(out / "bc" / "agent.pt")["policy"] for out in (straight, killed))
    assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want)
