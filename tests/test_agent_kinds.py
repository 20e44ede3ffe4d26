"""Issue 26's agent-kind checks: the smallest kind (``random-actions``, docs/interfaces.md "How to add an agent
kind") goes through `autonav retrain --agent` and `autonav eval` like the others, and each kind's stage names
in the registry are its retrain's own."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from autonav.agents import get_agent_kind
from autonav.cli import main
from autonav.search_space import baseline_architecture, save_architecture
from tests.stand_ins import TINY_CONFIG


@pytest.fixture()
def inputs(tmp_path: Path) -> tuple[Path, Path]:
    arch = tmp_path / "baseline.json"
    save_architecture(baseline_architecture(4, 32), arch, feature_dim=32)
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(yaml.safe_load(TINY_CONFIG.read_text())))
    return arch, config


def test_the_smallest_kind_retrains_and_evaluates_through_the_commands(inputs: tuple[Path, Path], tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    arch, config = inputs
    out = tmp_path / "run"
    assert main(["retrain", "--agent", "random-actions", "--arch", str(arch), "--config", str(config),
                 "--out", str(out), "--no-progress"]) == 0
    assert (out / "agent.pt").is_file() and "reached       write" in capsys.readouterr().out
    reports = []
    for name in ("a.json", "b.json"):
        assert main(["eval", "--checkpoint", str(out / "agent.pt"), "--episodes", "2", "--workers", "0",
                     "--out", str(tmp_path / name), "--no-progress"]) == 0
        reports.append(json.loads((tmp_path / name).read_text()))
    assert reports[0]["agent"] == "random-actions" and reports[0]["num_episodes"] == 2
    assert reports[0]["episodes"] == reports[1]["episodes"]  # the actions depend on the seeds alone
    assert main(["retrain", "--agent", "random-actions", "--blind", "--arch", str(arch), "--config", str(config),
                 "--out", str(tmp_path / "other")]) == 2
    assert "--blind: only for --agent gru" in capsys.readouterr().err


def test_each_kind_names_its_own_stages() -> None:
    from autonav.retrain.config import STAGES
    from autonav.topological.config import STAGES as TOPOLOGICAL_STAGES

    assert get_agent_kind("gru").stages == STAGES
    assert get_agent_kind("topological").stages == TOPOLOGICAL_STAGES
    assert get_agent_kind("random-actions").stages == ("write",)
