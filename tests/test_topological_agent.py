"""The topological agent end to end: any architecture as F_vis, the rollout hooks, retrain stages, eval."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from autonav.cli import main as autonav_main
from autonav.config import from_dict
from autonav.envs import ImageNavEnv
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig
from autonav.search_space import Architecture, baseline_architecture, reference_architecture, sample_architectures
from autonav.topological.checkpoint import build_agent, load_topological_agent
from autonav.topological.navigation import NavigationConfig
from autonav.topological.stages import parse_topological_stages, run_topological_retrain
from autonav.utils.checkpoint import load_checkpoint
from tests.stand_ins import TINY_SEARCH

pytestmark = pytest.mark.slow  # whole topological retrains: skipped by scripts/test.sh --fast

SIZE = 32
TINY_TOPOLOGICAL: dict = {
    **copy.deepcopy(TINY_SEARCH),
    "topological": {
        "task": {"max_steps": 24, "bands": ["easy"]},
        "memory": {"max_nodes": 8, "threshold": 0.6},
        "navigation": {"hidden_dim": 16, "gcn_layers": 2, "heads": 2, "actor_dim": 16, "hidden_size": 16,
                       "max_time": 64},
        "pairs": {"scenes": 1, "triplets": 16, "workers": 1, "triplets_per_shard": 8},
        "localization": {"iterations": 3, "batch_size": 4, "embed_dim": 8, "checkpoint_every": 2, "log_every": 1},
        "demos": {"demos": 3, "scenes": 1, "goals_per_demo": 2, "bands": ["easy"], "workers": 1,
                  "demos_per_shard": 2, "max_steps_per_goal": 40},
        "il": {"iterations": 4, "chunk_len": 4, "lanes": 2, "checkpoint_every": 2, "log_every": 2},
        "dagger": {"rounds": 2, "demos": 2, "scenes": 1, "goals_per_demo": 2, "bands": ["easy"],
                   "max_steps_per_goal": 12, "iterations": 2, "workers": 1},
        "ppo": {"total_steps": 16, "num_envs": 1, "num_minibatches": 1, "num_steps": 8, "vec_env": "dummy",
                "checkpoint_interval": 1},
        "validation": {"episodes": 1, "every": 4, "ppo_every": 2, "bands": ["easy"], "episodes_per_scene": 1},
    },
}


def tiny_config() -> ExperimentConfig:
    return from_dict(ExperimentConfig, copy.deepcopy(TINY_TOPOLOGICAL))


def _imagenav_obs(config: ExperimentConfig, seed: int = 0) -> dict:
    env = ImageNavEnv(config.topological.task.env_config(config.sim), "val")
    try:
        obs, _ = env.reset(seed=seed)
    finally:
        env.close()
    return {k: np.asarray(v)[None] for k, v in obs.items()}


@pytest.mark.parametrize("vis", ["baseline", "resnet18", "random-S", "random-L"])
def test_any_architecture_plugs_in_as_f_vis(vis: str) -> None:
    config = tiny_config()
    if vis == "baseline":
        arch = baseline_architecture(4, SIZE)
    elif vis == "resnet18":
        arch = reference_architecture("resnet18", 4, SIZE)
    else:
        space = vis.split("-")[1]
        arch = Architecture.from_indices(space, sample_architectures(space, 1, 3)[0], 4, SIZE)
    agent = build_agent(arch, baseline_architecture(4, SIZE), 32, 8, 16, 8, 4, 0.6,
                        NavigationConfig(hidden_dim=16, gcn_layers=2, heads=2, actor_dim=16, hidden_size=16))
    obs = _imagenav_obs(config)
    features, context = agent.encode_step(obs, torch.zeros(1))
    assert features.shape == (1, 32) and context.shape == (1, agent.policy.context_dim)
    out = agent.policy.act(features, context, torch.tensor([-1]), agent.policy.initial_hidden(1), torch.zeros(1))
    assert 0 <= int(out.action) < 4
    assert int(agent.memory.num_nodes()[0]) == 1  # the first view became node 0


def test_terminal_encoding_leaves_the_memory_alone() -> None:
    config = tiny_config()
    agent = build_agent(baseline_architecture(4, SIZE), baseline_architecture(4, SIZE), 32, 8, 16, 8, 4, 0.99,
                        NavigationConfig(hidden_dim=16, gcn_layers=2, heads=2, actor_dim=16, hidden_size=16))
    obs = _imagenav_obs(config)
    agent.encode_step(obs, torch.zeros(1))
    before = agent.memory.snapshot()
    other = _imagenav_obs(config, seed=5)
    _, context = agent.encode_terminal(other, torch.tensor([0]))
    after = agent.memory.snapshot()
    assert torch.equal(before.embeddings, after.embeddings) and torch.equal(before.valid, after.valid)
    # ... while the context it returns does include the terminal view (threshold 0.99: a new node).
    assert context.shape == (1, agent.policy.context_dim)


def test_stage_parsing_errors() -> None:
    assert parse_topological_stages(None, memory=False) == ["aux", "il", "dagger", "ppo"]
    with pytest.raises(ConfigError, match="loc"):
        parse_topological_stages("loc,il", memory=False)
    with pytest.raises(ConfigError, match="unknown stage"):
        parse_topological_stages("bc")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("topo")
    config = tiny_config()
    arch = baseline_architecture(4, SIZE)
    memory = run_topological_retrain(arch, config, root / "memory", data_dir=root / "data", progress=False)
    no_memory = run_topological_retrain(arch, config, root / "no-memory", memory=False, data_dir=root / "data",
                                    progress=False)
    assert memory.stage_reached == "ppo" and no_memory.stage_reached == "ppo"
    return {"root": root, "memory": root / "memory", "no-memory": root / "no-memory"}


def test_all_stages_write_their_files_and_resume_skips_them(trained: dict[str, Path]) -> None:
    out = trained["memory"]
    for name in ("agent.pt", "loc/localization.pt", "loc/eval.json", "il/agent.pt", "il/validation.json",
                 "dagger/agent.pt", "dagger/validation.json", "dagger/round_02/policy.pt", "ppo/agent.pt", "ppo/validation.json", "retrain_summary.json", "loc_architecture.json"):
        assert (out / name).is_file(), name
    again = run_topological_retrain(baseline_architecture(4, SIZE), tiny_config(), out, data_dir=trained["root"] / "data",
                                    resume=True, progress=False)
    assert again.stages_run == [] and again.stages_skipped == ["aux", "loc", "il", "dagger", "ppo"]
    with pytest.raises(ConfigError, match="already complete"):
        run_topological_retrain(baseline_architecture(4, SIZE), tiny_config(), out, data_dir=trained["root"] / "data",
                                progress=False)


def test_perception_stays_frozen_through_imitation_and_ppo(trained: dict[str, Path]) -> None:
    out = trained["memory"]
    ckpt = load_topological_agent(out / "ppo" / "last" / "agent.pt")  # what PPO trained (ppo.keep picks agent.pt)
    stage1 = load_checkpoint(out / "aux" / "encoder.pt")["model"]
    for key, tensor in ckpt.agent.encoder["vis"].state_dict().items():
        assert torch.equal(tensor, stage1[key]), key
    loc = load_checkpoint(out / "loc" / "localization.pt")["model"]
    for key, tensor in ckpt.agent.encoder["loc"].state_dict().items():
        assert torch.equal(tensor, loc[key]), key
    start = load_topological_agent(out / "dagger" / "agent.pt").agent.policy.state_dict()
    assert any(not torch.equal(start[k], v) for k, v in ckpt.agent.policy.state_dict().items())  # PPO moved the policy
    assert ckpt.stage == "ppo" and ckpt.agent.use_memory


def test_topological_ppo_keeps_its_start_unless_the_paired_gain_is_significant(trained: dict[str, Path]) -> None:
    # The GRU agent's keep rule (retrain.ppo.keep: significant, the default): the start is validated as
    # update 0, and PPO's best is handed on only when its paired SPL gain over the start is significant.
    out = trained["memory"]
    updates = [int(v["update"]) for v in json.loads((out / "ppo" / "validation.json").read_text())]
    assert updates[0] == 0 and len(updates) > 1
    kept = load_topological_agent(out / "ppo" / "agent.pt")
    assert (out / "ppo" / "best" / "agent.pt").is_file()
    gain = kept.provenance["ppo_gain_over_start"]
    kept_update = kept.provenance["ppo_kept_update"]
    if gain is None:  # the best validation was the start itself
        assert kept_update == 0
    else:
        assert (kept_update != 0) == (gain["low"] > 0)
    if kept_update == 0:
        start = load_topological_agent(out / "dagger" / "agent.pt").agent.policy.state_dict()
        assert all(torch.equal(start[k], v) for k, v in kept.agent.policy.state_dict().items())


def test_eval_reports_nodes_and_draws_the_graph(trained: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    code = autonav_main(["eval", "--checkpoint", str(trained["memory"] / "agent.pt"), "--episodes", "2",
                         "--workers", "0", "--maps", "1", "--bands", "easy", "--out", str(out), "--no-progress"])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["agent"] == "topological" and doc["memory"] and doc["num_episodes"] == 2
    assert all("nodes" in row and "nodes_added" in row for row in doc["episodes"])
    nodes = [row["nodes"] for row in doc["episodes"]]
    # every episode holds its start node and never more than the memory's capacity (memory.max_nodes: 8)
    assert all(1 <= n <= TINY_TOPOLOGICAL["topological"]["memory"]["max_nodes"] for n in nodes), nodes
    assert doc["nodes"]["max_nodes"] == max(nodes) and doc["nodes"]["mean_nodes"] == pytest.approx(sum(nodes) / 2)
    assert len(doc["files"]["graphs"]) == 1 and Path(doc["files"]["graphs"][0]).is_file()
    assert {"success", "spl"} <= set(doc["summary"])

    limited = tmp_path / "limited.json"
    assert autonav_main(["eval", "--checkpoint", str(trained["memory"] / "agent.pt"), "--episodes", "2",
                         "--workers", "0", "--maps", "0", "--bands", "easy", "--max-nodes", "1", "--out",
                         str(limited), "--no-progress"]) == 0
    assert json.loads(limited.read_text())["nodes"]["max_nodes"] == 1


def test_memoryless_agent_evaluates_without_nodes(trained: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    assert autonav_main(["eval", "--checkpoint", str(trained["no-memory"] / "agent.pt"), "--episodes", "1",
                         "--workers", "0", "--bands", "easy", "--out", str(out), "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    assert not doc["memory"] and doc["nodes"] == {} and "nodes" not in doc["episodes"][0]


def test_eval_errors_are_one_line(trained: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = autonav_main(["eval", "--checkpoint", str(trained["memory"] / "agent.pt"), "--max-nodes", "zero",
                         "--out", str(tmp_path / "x.json")])
    assert code == 2 and "--max-nodes" in capsys.readouterr().err
    code = autonav_main(["eval", "--checkpoint", str(trained["no-memory"] / "agent.pt"), "--max-nodes", "5",
                         "--out", str(tmp_path / "x.json")])
    assert code == 2 and "memory-less" in capsys.readouterr().err


def test_adopting_perception_from_another_architecture_is_refused(trained: dict[str, Path], tmp_path: Path) -> None:
    other = Architecture.from_string("S:c3-c3-c3-c3", 4, SIZE)
    with pytest.raises(ConfigError, match="--vis-from holds S:c7-c3-c3-c3"):
        run_topological_retrain(other, tiny_config(), tmp_path / "x", vis_from=trained["memory"], stages=["aux"],
                                progress=False)
    with pytest.raises(ConfigError, match="panorama"):
        config = tiny_config()
        config.topological.task.panorama = True
        run_topological_retrain(other, config, tmp_path / "y", progress=False)
