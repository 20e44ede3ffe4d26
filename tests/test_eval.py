"""`autonav eval`: aggregation and CIs on hand-made records, the SPL-vs-distance bins, the command end to end
(serial equals parallel, sampled mode is seeded), and its one-line errors for a checkpoint that does not match."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from scipy import stats

from autonav.cli import main
from autonav.config import to_dict
from autonav.metrics import EpisodeMetrics
from autonav.retrain.agent import TrainedAgent, load_agent, new_policy, save_agent
from autonav.retrain.evaluate import (
    evaluate_agent,
    make_episodes,
    summarize,
    task_config,
)
from autonav.retrain.plots import plot_spl_vs_distance, spl_by_distance
from autonav.experiment import ExperimentConfig
from autonav.search_space import Architecture, baseline_architecture, build_encoder
from autonav.sim.simulator import SimConfig
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.json_data import json_safe


def record(i: int, band: str, success: bool, spl: float, geodesic: float, collisions: int = 0) -> EpisodeMetrics:
    return EpisodeMetrics(episode_id=str(i), scene_id="procgen/90000", success=success, spl=spl, soft_spl=spl,
                          distance_to_goal=0.1 if success else 2.0, path_length=geodesic / max(spl, 0.5),
                          geodesic_distance=geodesic, collisions=collisions, steps=10, difficulty=band)


RECORDS = [record(0, "easy", True, 0.9, 2.0), record(1, "easy", True, 0.7, 2.5, 2), record(2, "easy", False, 0.0, 1.8),
           record(3, "medium", True, 0.5, 4.0, 1), record(4, "medium", False, 0.0, 3.2), record(5, "hard", False, 0.0, 7.5)]


def test_summary_means_and_t_intervals_overall_and_per_band() -> None:
    report = summarize(RECORDS)
    assert list(report["by_difficulty"]) == ["easy", "medium", "hard"]  # BANDS order, not alphabetical
    spl = report["summary"]["spl"]
    values = [0.9, 0.7, 0.0, 0.5, 0.0, 0.0]
    mean = sum(values) / 6
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / 5)
    assert spl["mean"] == pytest.approx(mean) and spl["n"] == 6
    assert spl["ci95"] == pytest.approx(stats.t.ppf(0.975, 5) * sd / math.sqrt(6))
    assert report["summary"]["success"]["mean"] == pytest.approx(0.5)
    assert report["summary"]["collisions"]["mean"] == pytest.approx(0.5)
    easy = report["by_difficulty"]["easy"]
    assert easy["success"]["mean"] == pytest.approx(2 / 3) and easy["spl"]["mean"] == pytest.approx(1.6 / 3)
    hard = report["by_difficulty"]["hard"]["spl"]
    assert hard["n"] == 1 and math.isnan(hard["ci95"])
    assert json_safe(hard)["ci95"] is None  # results.json stays strict JSON
    assert [r["episode_id"] for r in report["episodes"]] == [str(i) for i in range(6)]
    json.dumps(json_safe(report), allow_nan=False)


def test_spl_by_distance_bins_and_plot(tmp_path: Path) -> None:
    bins = spl_by_distance(RECORDS, bin_width=1.0)
    assert [(b["bin_low"], b["n"]) for b in bins] == [(1.0, 1), (2.0, 2), (3.0, 1), (4.0, 1), (7.0, 1)]
    assert bins[1]["mean"] == pytest.approx(0.8)
    path = plot_spl_vs_distance({"a": RECORDS, "b": RECORDS[:3]}, tmp_path / "spl.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def tiny_config() -> ExperimentConfig:
    config = ExperimentConfig(sim=SimConfig(width=32, height=32))
    config.retrain.max_steps = 30
    return config


def tiny_agent(tmp_path: Path, arch: Architecture | None = None) -> Path:
    config = to_dict(tiny_config())
    arch = arch or baseline_architecture(4, 32)
    torch.manual_seed(0)
    agent = TrainedAgent(arch=arch, feature_dim=16, encoder=build_encoder(arch, 16),
                         policy=new_policy(16, 8, seed=0), stage="bc", config=config)
    path = tmp_path / "agent.pt"
    save_agent(path, agent)
    return path


@pytest.mark.slow
def test_eval_command_end_to_end_parallel_equals_serial(tmp_path: Path, capsys) -> None:
    path = tiny_agent(tmp_path)
    out = tmp_path / "res" / "results.json"
    code = main(["eval", "--checkpoint", str(path), "--split", "test", "--episodes", "3", "--out", str(out),
                 "--workers", "2", "--envs", "3", "--maps", "2", "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "3 test episodes" in printed and "spl" in printed
    doc = json.loads(out.read_text())
    # an agent acts as it was validated: its retrain.temperature (1, sampled) unless a flag says otherwise
    assert doc["mode"] == "sampled" and doc["temperature"] == 1.0
    assert doc["num_episodes"] == 3 and len(doc["episodes"]) == 3
    assert set(doc["summary"]) >= {"success", "spl", "soft_spl", "distance_to_goal", "path_length", "collisions"}
    assert all(r["steps"] <= 30 for r in doc["episodes"])
    assert (tmp_path / "res" / "results_spl_vs_distance.png").is_file()
    assert len(list((tmp_path / "res" / "results_maps").glob("*.png"))) == 2

    agent = load_agent(path)
    config = tiny_config()
    episodes = make_episodes("test", 3, 0, config.sim)
    serial = evaluate_agent(agent, episodes, task_config(config.sim, config.retrain), temperature=1.0, workers=0)
    assert [r.as_dict() for r in serial.records] == doc["episodes"]  # batched vector env == one env at a time

    twice = [episodes[0], episodes[0]]
    sampled = evaluate_agent(agent, twice, task_config(config.sim, config.retrain), temperature=1.0, seed=1).records
    assert sampled[0] == sampled[1]  # seeded per (seed, episode), whatever the worker layout


def test_eval_action_rule_flags(tmp_path: Path, capsys) -> None:
    from autonav.retrain.evaluate import acting_temperature

    def rule(deterministic: bool | None, temperature: float | None, trained: dict | None) -> float:
        return acting_temperature(deterministic, temperature, trained)

    assert rule(None, None, {"retrain": {"temperature": 0.7}}) == 0.7  # as validated
    assert rule(None, None, {"retrain": {}}) == 0.0  # written before the setting: validated argmax
    assert rule(True, None, {"retrain": {"temperature": 0.7}}) == 0.0
    assert rule(False, None, None) == 1.0 and rule(False, 0.5, None) == 0.5 and rule(None, 0.0, None) == 0.0
    path = tiny_agent(tmp_path)
    for flags, message in ((["--deterministic", "--temperature", "0.5"], "--temperature: not with --deterministic"),
                           (["--temperature", "-1"], "--temperature: expected 0 (argmax) or a value in (0, 10]")):
        assert main(["eval", "--checkpoint", str(path), "--out", str(tmp_path / "r.json"), *flags]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1


def test_eval_rejects_weights_that_do_not_match_the_architecture(tmp_path: Path, capsys) -> None:
    path = tiny_agent(tmp_path)
    state = load_checkpoint(path)
    other = tiny_agent(tmp_path / "other", Architecture("S", ("conv5x5", "conv3x3", "conv3x3", "conv3x3"), 4, 32))
    state["architecture"] = load_checkpoint(other)["architecture"]  # the weights stay the baseline's
    bad = tmp_path / "mismatch.pt"
    save_checkpoint(bad, state)
    code = main(["eval", "--checkpoint", str(bad), "--episodes", "1", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert "encoder (S:c5-c3-c3-c3) weights do not match" in err and "features.0" in err

    for broken, message in ((tmp_path / "nope.pt", "checkpoint not found"),):
        assert main(["eval", "--checkpoint", str(broken), "--out", str(tmp_path / "r.json")]) == 2
        assert message in capsys.readouterr().err
    not_agent = tmp_path / "not_agent.pt"
    save_checkpoint(not_agent, {"model": {}})
    assert main(["eval", "--checkpoint", str(not_agent), "--out", str(tmp_path / "r.json")]) == 2
    assert "not an agent checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize(("edit", "message"), [
    (lambda s: s.__setitem__("channels", ["rgb"]), "stack 3 input channels but the encoder"),
    (lambda s: s.__setitem__("channels", ["rgb", "sonar"]), "unknown image channel 'sonar'"),
    (lambda s: s["config"]["sim"].update(width=128, height=128), "takes [32, 32] images but its config renders"),
])
def test_eval_rejects_an_agent_whose_sensors_do_not_match_the_environment(tmp_path: Path, capsys, edit,
                                                                          message: str) -> None:
    state = load_checkpoint(tiny_agent(tmp_path))
    edit(state)  # weights still match the architecture: only the sensors were hand-edited
    bad = tmp_path / "edited.pt"
    save_checkpoint(bad, state)
    code = main(["eval", "--checkpoint", str(bad), "--episodes", "1", "--workers", "0",
                 "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert message in err and str(bad) in err
