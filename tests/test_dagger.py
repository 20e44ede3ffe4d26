"""DAgger between BC and PPO: expert labels at the learner's own poses, the mixing schedule, aggregation,
resume, refusal of data another policy collected, and the one-line config errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from autonav.cli import main
from autonav.errors import ConfigError
from autonav.retrain import dagger
from autonav.retrain.agent import load_agent, save_agent
from autonav.search_space import baseline_architecture, save_architecture
from autonav.sim.agent import AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import parse_scene_id
from autonav.utils.checkpoint import load_checkpoint
from stand_ins import TINY_SEARCH

pytestmark = pytest.mark.slow  # a whole aux -> BC -> DAgger retrain: skipped by scripts/test.sh --fast

ROUNDS, EPISODES = 2, 3
DAGGER_STEPS = 12  # below the retrain's 30-step limit: rollouts stop here
TINY = {
    **TINY_SEARCH,
    "retrain": {
        "hidden_size": 16,
        "max_steps": 30,
        "bc": {"iterations": 6, "chunk_len": 8, "lanes": 2, "checkpoint_every": 3, "log_every": 2},
        "dagger": {"rounds": ROUNDS, "episodes": EPISODES, "episodes_per_scene": 3, "iterations": 4, "workers": 0,
                   "beta": 0.5, "beta_decay": 0.5, "bands": ["easy"], "max_steps": DAGGER_STEPS},
        "validation": {"episodes": 2, "every": 6, "bands": ["easy"]},
    },
}


def retrain(config: Path, arch: Path, out: Path, *extra: str) -> int:
    return main(["retrain", "--arch", str(arch), "--config", str(config), "--out", str(out), "--no-progress", *extra])


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def shard_arrays(round_dir: Path) -> dict[str, np.ndarray]:
    files = sorted((round_dir / "data").glob("shard_*.npz"))
    parts = [{k: v for k, v in np.load(f).items() if k != "outcomes"} for f in files]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("dagger")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    arch = root / "baseline.json"
    save_architecture(baseline_architecture(4, 32), arch, feature_dim=32)
    out = root / "run"
    assert retrain(config, arch, out, "--stages", "aux,bc,dagger") == 0
    return {"root": root, "config": config, "arch": arch, "out": out}


def test_mixing_rate_decays_geometrically() -> None:
    assert [dagger.mixing_rate(i, 0.8, 0.5) for i in (1, 2, 3)] == [0.8, 0.4, 0.2]
    assert dagger.mixing_rate(4, 0.0, 0.5) == 0.0
    with pytest.raises(ValueError):
        dagger.mixing_rate(0, 0.5, 0.5)


def test_rounds_write_their_files_and_aggregate(run: dict[str, Path]) -> None:
    out = run["out"]
    assert load_agent(out / "agent.pt").stage == "dagger"
    rounds = json.loads((out / "dagger" / "validation.json").read_text())
    assert [r["round"] for r in rounds] == [1, 2] and [r["beta"] for r in rounds] == [0.5, 0.25]
    bc_demos = len(load_checkpoint(out / "bc" / "features.pt")["demos"])
    # D <- D u D_i: round i trains on the demonstrations plus every round so far
    assert [r["demonstrations"] for r in rounds] == [bc_demos + EPISODES, bc_demos + 2 * EPISODES]
    for r in (1, 2):
        index = json.loads((out / "dagger" / f"round_{r:02d}" / "data" / "index.json").read_text())
        assert index["complete"] and index["provenance"]["round"] == r
        assert sum(s["episodes"] for s in index["shards"]) == EPISODES
        steps = np.bincount(shard_arrays(out / "dagger" / f"round_{r:02d}")["episode"])
        assert steps.max() == DAGGER_STEPS  # dagger.max_steps cuts the rollouts (not the task's 30)
    before, after = load_checkpoint(out / "bc" / "agent.pt"), load_checkpoint(out / "dagger" / "agent.pt")
    assert all(torch.equal(before["encoder"][k], after["encoder"][k]) for k in before["encoder"])
    # keep: best - the agent is the round (0 = the BC agent) with the best validation SPL, earliest on ties
    start = json.loads((out / "dagger" / "start_validation.json").read_text())
    spls = [start["spl"], *(r["validation"]["spl"] for r in rounds)]
    kept = int(np.argmax(spls))
    assert after["provenance"]["dagger_kept_round"] == kept
    source = before["policy"] if kept == 0 else load_checkpoint(out / "dagger" / f"round_{kept:02d}" / "policy.pt")["policy"]
    assert all(torch.equal(source[k], after["policy"][k]) for k in source)
    last = load_checkpoint(out / "dagger" / "round_02" / "policy.pt")["policy"]
    assert any(not torch.equal(before["policy"][k], last[k]) for k in before["policy"]), "DAgger did not train"


def test_labels_are_the_experts_at_the_poses_the_mixture_visited(run: dict[str, Path]) -> None:
    data = shard_arrays(run["out"] / "dagger" / "round_01")
    index = json.loads((run["out"] / "dagger" / "round_01" / "data" / "index.json").read_text())
    episodes = dagger.round_episodes(dagger.RoundSpec(1, EPISODES, 3, ("easy",), 0.5, TINY["seed"], 0),
                                     SimConfig(width=32, height=32))
    sim = Simulator(parse_scene_id(episodes[0].scene_id), SimConfig(width=32, height=32))
    checked = 0
    for i in range(0, len(data["action"]), 3):
        episode = episodes[int(data["episode"][i])]
        assert parse_scene_id(episode.scene_id) == int(data["scene"][i])
        expert = ShortestPathExpert(sim, episode.goal_xy, 0.2, with_stop=False)
        x, y, yaw = data["pose"][i]
        np.testing.assert_array_equal(expert.action_probs(AgentState(x, y, yaw)), data["label"][i])
        checked += 1
    sim.close()
    assert checked > 5
    # beta = 0.5: the executed action is the learner's where they differ from the expert's choice
    took_learner = data["action"] == data["learner"]
    took_expert = data["action"] == data["label"].argmax(axis=1)
    assert np.all(took_learner | took_expert) and took_learner.any()
    assert index["provenance"]["beta"] == 0.5


def test_pure_expert_rollouts_follow_the_expert(run: dict[str, Path], tmp_path: Path) -> None:
    agent = load_agent(run["out"] / "bc" / "agent.pt")
    collector = tmp_path / "collector.pt"
    digest = dagger.save_collector(collector, agent)
    from autonav.retrain.evaluate import task_config
    from autonav.experiment import ExperimentConfig
    from autonav.config import from_dict

    config = from_dict(ExperimentConfig, TINY)
    spec = dagger.RoundSpec(1, 2, 2, ("easy",), 1.0, 0, 0)
    fields = dagger.task_fields(task_config(config.sim, config.retrain))
    dagger.collect_round(tmp_path / "data", spec, collector, digest, fields, config.sim)
    data = dict(np.load(tmp_path / "data" / "shard_00000.npz"))
    assert data["outcomes"].shape == (2, len(dagger.OUTCOMES))
    np.testing.assert_array_equal(data["action"], data["label"].argmax(axis=1))
    with pytest.raises(ConfigError, match="another policy"):  # the same folder, another collecting policy
        dagger.collect_round(tmp_path / "data", spec, collector, "0" * 64, fields, config.sim)


def test_interrupted_dagger_resumes_to_the_same_agent(run: dict[str, Path]) -> None:
    out = run["root"] / "interrupted"
    shutil.copytree(run["out"], out)
    round2 = out / "dagger" / "round_02"
    (round2 / "policy.pt").unlink()
    shutil.rmtree(round2 / "train")
    (round2 / "data" / "shard_00000.npz").unlink()  # killed while collecting round 2
    for name in ("agent.pt", "dagger/agent.pt"):
        (out / name).unlink()
    assert retrain(run["config"], run["arch"], out, "--stages", "dagger", "--resume") == 0
    reference = load_checkpoint(run["out"] / "dagger" / "agent.pt")["policy"]
    resumed = load_checkpoint(out / "dagger" / "agent.pt")["policy"]
    assert all(torch.equal(reference[k], resumed[k]) for k in reference)


def test_a_round_collected_by_another_policy_is_refused(run: dict[str, Path], capsys) -> None:
    out = run["root"] / "foreign"
    shutil.copytree(run["out"], out)
    (out / "dagger" / "round_01" / "policy.pt").unlink()
    (out / "dagger" / "agent.pt").unlink()
    # BC is redone with other weights: its policy did not collect round 1
    agent = load_agent(out / "bc" / "agent.pt")
    with torch.no_grad():
        agent.policy.actor.bias.add_(1.0)
    save_agent(out / "bc" / "agent.pt", agent)
    assert retrain(run["config"], run["arch"], out, "--stages", "dagger", "--resume") == 2
    assert "collected by another policy" in one_line_error(capsys)


def test_dagger_without_bc_is_refused(run: dict[str, Path], capsys) -> None:
    assert retrain(run["config"], run["arch"], run["root"] / "fresh", "--stages", "dagger") == 2
    assert "stage dagger starts from the BC agent; run --stages bc first" in one_line_error(capsys)
    assert not (run["root"] / "fresh").exists()


@pytest.mark.parametrize(("change", "message"), [
    ({"rounds": 0}, "rounds: expected >= 1"),
    ({"max_steps": 0}, "max_steps: expected >= 1"),
    ({"beta": 1.5}, "beta: expected a value in [0, 1]"),
    ({"beta_decay": -0.1}, "beta_decay: expected a value in [0, 1]"),
    ({"workers": -1}, "retrain.dagger.workers: expected >= 0, got -1"),
    ({"envs": -2}, "retrain.dagger.envs: expected >= 0, got -2"),
    ({"bands": ["far"]}, "retrain.dagger.bands[0]: unknown difficulty band 'far'"),
    ({"lr": 0}, "lr: expected > 0"),
    ({"keep": "first"}, "retrain.dagger.keep"),
])
def test_dagger_settings_out_of_range_are_one_line_errors(run: dict[str, Path], capsys, change: dict,
                                                          message: str) -> None:
    bad = run["root"] / "bad.yaml"
    bad.write_text(yaml.safe_dump({**TINY, "retrain": {**TINY["retrain"],
                                                       "dagger": {**TINY["retrain"]["dagger"], **change}}}))
    assert retrain(bad, run["arch"], run["root"] / "never") == 2
    assert message in one_line_error(capsys)


def test_the_learner_acts_as_it_is_evaluated_and_collection_is_reproducible(run: dict[str, Path],
                                                                            tmp_path: Path) -> None:
    from autonav.config import from_dict
    from autonav.retrain.evaluate import task_config
    from autonav.experiment import ExperimentConfig

    agent = load_agent(run["out"] / "bc" / "agent.pt")
    collector = tmp_path / "collector.pt"
    digest = dagger.save_collector(collector, agent)
    config = from_dict(ExperimentConfig, TINY)
    task = dagger.task_fields(task_config(config.sim, config.retrain))

    def collect(name: str, temperature: float) -> dict[str, np.ndarray]:
        spec = dagger.RoundSpec(1, 2, 2, ("easy",), 0.0, 0, 0, temperature)
        dagger.collect_round(tmp_path / name, spec, collector, digest, task, config.sim)
        return dict(np.load(tmp_path / name / "shard_00000.npz"))

    first, again, argmax = collect("a", 1.0), collect("b", 1.0), collect("c", 0.0)
    for key in first:  # sampled actions come from a generator seeded per episode
        np.testing.assert_array_equal(first[key], again[key])
    assert json.loads((tmp_path / "a" / "index.json").read_text())["provenance"]["temperature"] == 1.0
    n = min(len(first["learner"]), len(argmax["learner"]))
    assert not np.array_equal(first["learner"][:n], argmax["learner"][:n]), "temperature 1 did not sample"
    # the greedy learner's first action is its argmax at the start pose
    with torch.no_grad():
        from autonav.policy import NO_ACTION, encode_pointgoal
        goal = encode_pointgoal(torch.from_numpy(argmax["pointgoal"][:1]))
        out = agent.policy.act(torch.from_numpy(argmax["feature"][:1]), goal,
                               torch.tensor([NO_ACTION]), agent.policy.initial_hidden(1), torch.zeros(1),
                               deterministic=True)
    assert int(out.action) == int(argmax["learner"][0])


def test_batched_collection_gives_the_per_shard_collectors_data(run: dict[str, Path], tmp_path: Path) -> None:
    """The vector-env collector (envs side by side, one batched forward) keeps every episode's RNG streams,
    so labels, poses, learner and executed actions match the one-env-per-worker collector exactly."""
    from autonav.config import from_dict
    from autonav.retrain.evaluate import task_config
    from autonav.experiment import ExperimentConfig

    agent = load_agent(run["out"] / "bc" / "agent.pt")
    collector = tmp_path / "collector.pt"
    digest = dagger.save_collector(collector, agent)
    config = from_dict(ExperimentConfig, TINY)
    task = dagger.task_fields(task_config(config.sim, config.retrain))

    def collect(name: str, envs: int, groups: int = 1) -> tuple[dict[str, np.ndarray], np.ndarray]:
        spec = dagger.RoundSpec(1, 10, 5, ("easy",), 0.5, 0, 0, 1.0, envs,  # 2 shards, expert mixed in, sampled
                                groups=groups)
        dagger.collect_round(tmp_path / name, spec, collector, digest, task, config.sim)
        files = sorted((tmp_path / name).glob("shard_*.npz"))
        parts = [dict(np.load(f)) for f in files]
        return ({k: np.concatenate([q[k] for q in parts]) for k in parts[0] if k != "outcomes"},
                np.concatenate([q["outcomes"] for q in parts]))

    serial, serial_outcomes = collect("serial", 0)
    assert len(serial_outcomes) == 10
    # One vector env, and two groups stepped as a pipeline (one acts while the other steps).
    for name, envs, groups in (("batched", 3, 1), ("pipelined", 4, 2)):
        batched, batched_outcomes = collect(name, envs, groups)
        for key in ("action", "label", "learner", "pose", "episode", "step", "scene", "pointgoal"):
            np.testing.assert_array_equal(serial[key], batched[key], err_msg=f"{name}: {key}")
        np.testing.assert_allclose(serial["feature"], batched["feature"], atol=1e-5)
        np.testing.assert_array_equal(serial_outcomes, batched_outcomes)
        assert 0.0 < batched_outcomes[:, 4].mean() < 1.0  # both the expert and the learner acted


def test_deleted_or_torn_round_data_are_collected_again_on_resume(run: dict[str, Path]) -> None:
    """Issue 28, item 5.4: a finished round whose data/ was deleted, or whose shard was truncated, re-collects
    it on --resume (same collector, same spec: the same data) instead of a FileNotFoundError/BadZipFile."""
    out = run["root"] / "torn"
    shutil.copytree(run["out"], out)
    shutil.rmtree(out / "dagger" / "round_01" / "data")
    shard = out / "dagger" / "round_02" / "data" / "shard_00000.npz"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    for name in ("agent.pt", "dagger/agent.pt"):
        (out / name).unlink()
    assert retrain(run["config"], run["arch"], out, "--stages", "dagger", "--resume") == 0
    for r in ("round_01", "round_02"):
        again, before = shard_arrays(out / "dagger" / r), shard_arrays(run["out"] / "dagger" / r)
        assert all(np.array_equal(again[k], before[k]) for k in before)
    reference = load_checkpoint(run["out"] / "dagger" / "agent.pt")["policy"]
    resumed = load_checkpoint(out / "dagger" / "agent.pt")["policy"]
    assert all(torch.equal(reference[k], resumed[k]) for k in reference)


def test_a_round_without_data_or_collector_names_the_folder_to_delete(run: dict[str, Path], capsys) -> None:
    out = run["root"] / "no-collector"
    shutil.copytree(run["out"], out)
    shutil.rmtree(out / "dagger" / "round_01" / "data")
    (out / "dagger" / "round_01" / "collector.pt").unlink()
    (out / "dagger" / "agent.pt").unlink()
    assert retrain(run["config"], run["arch"], out, "--stages", "dagger", "--resume") == 2
    err = one_line_error(capsys)
    assert f"delete {out / 'dagger' / 'round_01'} and run again with --resume" in err
