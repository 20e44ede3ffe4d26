"""The agent registry (redesign issue 13): kinds by name and by checkpoint format, each kind's agent.pt with
its task spec (format 2) and the format-1 files it still reads, and `autonav retrain` / `autonav eval`
dispatching once through it (a flag of the other kind is a one-line error; eval parses no experiment config)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import torch

from autonav.agents import agent_kinds, get_agent_kind, kind_of_checkpoint, option, register_agent
from autonav.agents.registry import UnknownAgentError
from autonav.cli import main
from autonav.config import from_dict, to_dict
from autonav.envs.task import TaskSpec
from autonav.errors import CheckpointError
from autonav.experiment import ExperimentConfig
from autonav.search_space import baseline_architecture
from autonav.sim.simulator import SimConfig
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from tests.stand_ins import TINY_SEARCH, save_tiny_agent

SIZE = 32
TINY_TOPOLOGICAL: dict = {
    **copy.deepcopy(TINY_SEARCH),
    "topological": {
        "task": {"max_steps": 12, "bands": ["easy"], "success_distance": 0.8},
        "memory": {"max_nodes": 6, "threshold": 0.6},
        "navigation": {"hidden_dim": 16, "gcn_layers": 1, "heads": 2, "actor_dim": 16, "hidden_size": 16,
                       "max_time": 16},
        "localization": {"embed_dim": 8},
    },
}


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def gru_config() -> ExperimentConfig:
    config = from_dict(ExperimentConfig, copy.deepcopy(TINY_SEARCH))
    config.retrain.max_steps = 9
    config.retrain.temperature = 0.5
    config.retrain.hidden_size = 8
    return config


def topological_config() -> ExperimentConfig:
    return from_dict(ExperimentConfig, copy.deepcopy(TINY_TOPOLOGICAL))


def states_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# ------------------------------------------------------------------------------------------------ registry
def test_kinds_are_found_by_name_and_by_format() -> None:
    from autonav.retrain.agent import AGENT_FORMAT
    from autonav.topological.checkpoint import FORMAT

    assert agent_kinds()[:2] == ("gru", "topological")
    assert get_agent_kind("gru").formats == (AGENT_FORMAT,)
    assert get_agent_kind("topological").formats == (FORMAT,)
    assert kind_of_checkpoint({"format": FORMAT}, "x.pt").name == "topological"
    with pytest.raises(CheckpointError, match="x.pt: not an agent checkpoint .format='nope'"):
        kind_of_checkpoint({"format": "nope"}, "x.pt")


def test_an_unknown_kind_is_one_line_listing_the_known_ones(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(UnknownAgentError) as info:
        get_agent_kind("transformer")
    message = str(info.value)
    assert len(message.splitlines()) == 1
    assert "'transformer'" in message and "known: gru, topological" in message
    assert main(["retrain", "--agent", "transformer", "--arch", "a.json", "--config", "c.yaml", "--out", "o"]) == 2
    assert "--agent: unknown agent kind 'transformer' (known: gru, topological" in one_line_error(capsys)


def test_register_refuses_a_name_or_a_format_twice() -> None:
    gru = get_agent_kind("gru")
    parts = dict(summary="x", retrain_options=gru.retrain_options, eval_options=gru.eval_options, build=gru.build,
                 save=gru.save, load=gru.load, task_spec=gru.task_spec, retrain=gru.retrain, evaluator=gru.evaluator)
    with pytest.raises(ValueError, match="already registered"):
        register_agent("gru", formats=("another",), **parts)
    with pytest.raises(ValueError, match="already read by 'gru'"):
        register_agent("gru2", formats=gru.formats, **parts)
    with pytest.raises(ValueError, match="--flag"):
        option(None, "blind", "no dashes")
    assert agent_kinds()[:2] == ("gru", "topological") and "gru2" not in agent_kinds()


# ---------------------------------------------------------------------------------------- save / load
def test_gru_agent_round_trips_with_its_task_spec(tmp_path: Path) -> None:
    from autonav.retrain.agent import AGENT_FORMAT_VERSION
    from autonav.retrain.evaluate import task_config

    kind, config = get_agent_kind("gru"), gru_config()
    agent = kind.build(baseline_architecture(4, SIZE), config, kind.retrain_options(blind=True))
    path = tmp_path / "agent.pt"
    kind.save(path, agent)
    state = load_checkpoint(path)
    assert state["format_version"] == AGENT_FORMAT_VERSION == 2
    assert set(state["config"]) == {f for f in TaskSpec.__dataclass_fields__}  # the task spec, not the tree
    assert "encoder" not in state["config"] and "retrain" not in state["config"]
    loaded = kind.load(path, None)
    assert states_equal(loaded.encoder, agent.encoder) and states_equal(loaded.policy, agent.policy)
    assert loaded.blind and loaded.stage == "init" and loaded.config == {}
    task = kind.task_spec(loaded, str(path))
    assert task == TaskSpec.from_env_config(task_config(config.sim, config.retrain))
    assert (task.task, task.max_steps, task.sim.height, task.success_distance) == ("pointnav", 9, SIZE, 0.2)
    assert loaded.acting_temperature() == 0.5
    kind.save(tmp_path / "again.pt", loaded)  # a loaded agent saves the same spec again
    assert load_checkpoint(tmp_path / "again.pt")["config"] == state["config"]


def test_topological_agent_round_trips_with_its_task_spec(tmp_path: Path) -> None:
    from autonav.topological.checkpoint import FORMAT_VERSION

    kind, config = get_agent_kind("topological"), topological_config()
    ckpt = kind.build(baseline_architecture(4, SIZE), config, kind.retrain_options())
    path = tmp_path / "agent.pt"
    kind.save(path, ckpt)
    state = load_checkpoint(path)
    assert state["format_version"] == FORMAT_VERSION == 2 and "topological" not in state["config"]
    loaded = kind.load(path, state)
    assert states_equal(loaded.agent, ckpt.agent) and loaded.agent.use_memory and loaded.config == {}
    task = kind.task_spec(loaded, str(path))
    assert task == TaskSpec.from_env_config(config.topological.task.env_config(config.sim))
    assert (task.task, task.max_steps, task.bands, task.success_distance, task.use_stop, task.goal_depth) == \
        ("imagenav", 12, ["easy"], 0.8, True, True)
    memoryless = kind.build(baseline_architecture(4, SIZE), config, kind.retrain_options(no_memory=True))
    kind.save(tmp_path / "nm.pt", memoryless)
    assert not kind.load(tmp_path / "nm.pt", None).agent.use_memory


def _as_format_1(path: Path, tree: dict, out: Path) -> Path:
    """``path`` rewritten as format 1 wrote it: the whole experiment config tree under ``config``."""
    state = load_checkpoint(path)
    state["format_version"] = 1
    state["config"] = tree
    state.pop("temperature", None)
    save_checkpoint(out, state)
    return out


def test_format_1_checkpoints_still_load_their_task_from_the_config_tree(tmp_path: Path) -> None:
    from autonav.retrain.agent import load_agent
    from autonav.topological.checkpoint import load_topological_agent

    gru = get_agent_kind("gru")
    config = gru_config()
    gru.save(tmp_path / "new.pt", gru.build(baseline_architecture(4, SIZE), config))
    tree = json.loads(json.dumps(to_dict(config)))
    tree["a_section_from_the_future"] = {"x": 1}  # schema drift elsewhere in the tree does not matter
    old = load_agent(_as_format_1(tmp_path / "new.pt", tree, tmp_path / "old.pt"))
    assert old.task_spec() == load_agent(tmp_path / "new.pt").task_spec()
    assert old.acting_temperature() == 0.5 and old.config == tree  # the tree stays for format-1 readers
    del tree["retrain"]["temperature"]  # written before that setting: validated argmax
    assert load_agent(_as_format_1(tmp_path / "new.pt", tree, tmp_path / "old2.pt")).acting_temperature() == 0.0

    topo = get_agent_kind("topological")
    tconfig = topological_config()
    topo.save(tmp_path / "tnew.pt", topo.build(baseline_architecture(4, SIZE), tconfig))
    ttree = json.loads(json.dumps(to_dict(tconfig)))
    ttree["topological"]["a_section_from_the_future"] = {}
    told = load_topological_agent(_as_format_1(tmp_path / "tnew.pt", ttree, tmp_path / "told.pt"))
    assert told.task_spec() == load_topological_agent(tmp_path / "tnew.pt").task_spec()


@pytest.mark.parametrize("kind_name", ["gru", "topological"])
def test_other_format_versions_are_refused_in_one_line_naming_the_version(tmp_path: Path, kind_name: str,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    kind = get_agent_kind(kind_name)
    config = gru_config() if kind_name == "gru" else topological_config()
    kind.save(tmp_path / "a.pt", kind.build(baseline_architecture(4, SIZE), config))
    state = load_checkpoint(tmp_path / "a.pt")
    state["format_version"] = 3
    save_checkpoint(tmp_path / "v3.pt", state)
    with pytest.raises(CheckpointError, match="format_version 3 is not supported"):
        kind.load(tmp_path / "v3.pt", None)
    assert main(["eval", "--checkpoint", str(tmp_path / "v3.pt"), "--out", str(tmp_path / "r.json")]) == 2
    assert "format_version 3" in one_line_error(capsys)
    state["format_version"], state["config"] = 2, {"task": "pointnav", "sim": {"width": "wide"}}
    save_checkpoint(tmp_path / "bad.pt", state)
    with pytest.raises(CheckpointError, match="stored task spec .config. is invalid .sim.width"):
        kind.load(tmp_path / "bad.pt", None)


# -------------------------------------------------------------------------------------------------- eval
def _no_experiment_config(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(self, *args, **kwargs):  # noqa: ANN001
        raise AssertionError("autonav eval built an ExperimentConfig")

    monkeypatch.setattr(ExperimentConfig, "__init__", refuse)


@pytest.mark.slow
def test_eval_of_a_gru_agent_never_builds_an_experiment_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = save_tiny_agent(tmp_path / "agent.pt", max_steps=8)  # format 2
    tree = json.loads(json.dumps(to_dict(ExperimentConfig(sim=SimConfig(width=32, height=32)))))
    tree["retrain"]["max_steps"] = 8
    old = _as_format_1(path, tree, tmp_path / "old.pt")
    _no_experiment_config(monkeypatch)
    docs = []
    for checkpoint in (path, old):
        out = tmp_path / f"{checkpoint.stem}.json"
        assert main(["eval", "--checkpoint", str(checkpoint), "--episodes", "2", "--workers", "0", "--maps", "1",
                     "--out", str(out), "--no-progress"]) == 0
        docs.append(json.loads(out.read_text()))
    assert docs[0]["agent"] == "gru" and all(r["steps"] <= 8 for r in docs[0]["episodes"])
    assert docs[0]["episodes"] == docs[1]["episodes"]  # the format-1 file scores the same


def test_eval_of_a_topological_agent_reads_its_task_spec(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    kind = get_agent_kind("topological")
    path = tmp_path / "agent.pt"
    kind.save(path, kind.build(baseline_architecture(4, SIZE), topological_config()))
    _no_experiment_config(monkeypatch)
    out = tmp_path / "r.json"
    assert main(["eval", "--checkpoint", str(path), "--episodes", "1", "--workers", "0", "--maps", "0",
                 "--max-nodes", "3", "--out", str(out), "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    assert doc["agent"] == "topological" and doc["bands"] == ["easy"] and doc["max_nodes"] == 3
    assert doc["episodes"][0]["steps"] <= 12 and doc["episodes"][0]["difficulty"] == "easy"


def test_a_flag_of_the_other_kind_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gru_agent = save_tiny_agent(tmp_path / "gru.pt")
    topo = get_agent_kind("topological")
    topo_agent = tmp_path / "topo.pt"
    topo.save(topo_agent, topo.build(baseline_architecture(4, SIZE), topological_config()))
    cases = [
        (["eval", "--checkpoint", str(gru_agent), "--max-nodes", "5"],
         f"--max-nodes: only for topological agents ({gru_agent} is a gru agent)"),
        (["eval", "--checkpoint", str(topo_agent), "--temperature", "0.5"],
         f"--temperature: only for gru agents ({topo_agent} is a topological agent)"),
        (["eval", "--checkpoint", str(topo_agent), "--envs", "2"], "--envs: only for gru agents"),
        (["retrain", "--agent", "gru", "--no-memory"], "--no-memory: only for --agent topological "
                                                       "(this run is --agent gru)"),
        (["retrain", "--loc-from", "x"], "--loc-from: only for --agent topological"),
        (["retrain", "--agent", "topological", "--blind"], "--blind: only for --agent gru "
                                                           "(this run is --agent topological)"),
        (["retrain", "--agent", "topological", "--no-memory", "--loc-arch", "l.json"],
         "--loc-arch: the memory-less agent (--no-memory) has no localisation network"),
    ]
    for argv, message in cases:
        if argv[0] == "eval":
            argv = [*argv, "--out", str(tmp_path / "r.json")]
        else:
            argv = [*argv, "--arch", "a.json", "--config", "c.yaml", "--out", str(tmp_path / "o")]
        assert main(argv) == 2, argv
        assert message in one_line_error(capsys), argv
    assert not (tmp_path / "r.json").exists() and not (tmp_path / "o").exists()


def test_eval_bands_apply_to_either_kind(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = save_tiny_agent(tmp_path / "agent.pt", max_steps=4)
    out = tmp_path / "r.json"
    assert main(["eval", "--checkpoint", str(path), "--episodes", "2", "--bands", "hard", "--workers", "0",
                 "--maps", "0", "--out", str(out), "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    assert doc["bands"] == ["hard"] and {r["difficulty"] for r in doc["episodes"]} == {"hard"}
    assert main(["eval", "--checkpoint", str(path), "--bands", "far", "--out", str(out)]) == 2
    assert "--bands: unknown difficulty band 'far'" in one_line_error(capsys)
