"""`autonav rank` on a tiny world: trials resume to the same result, one set of episodes, one-line refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from autonav.cli import main
from autonav.errors import ConfigError
from autonav.search_space import Architecture, save_architecture
from autonav.studies.ranking import RankOptions, run_study
from stand_ins import TINY_SEARCH

TINY = {
    **TINY_SEARCH,
    "retrain": {"hidden_size": 16, "max_steps": 30,
                "bc": {"iterations": 8, "chunk_len": 8, "lanes": 2, "checkpoint_every": 4, "log_every": 2},
                "validation": {"episodes": 1, "bands": ["easy"]}},
}

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rank") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


def options(config: Path, out: Path, **kw: object) -> RankOptions:
    return RankOptions(config=config, out=out, archs=0, episodes=3, episodes_per_scene=3, heldout=4, **kw)


@pytest.fixture(scope="module")
def finished(config: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("rank") / "study"
    report = run_study(options(config, out))
    assert report["finished"] == report["of"] == 3  # SplitNet and the two corners
    return out


def _results(out: Path) -> dict[str, dict]:
    return {p.parent.parent.name: json.loads(p.read_text()) for p in sorted((out / "archs").glob("*/seed0/result.json"))}


def test_a_trial_killed_mid_bc_resumes_to_the_uninterrupted_result(config: Path, finished: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from autonav.retrain.bc import BCTrainer

    out = tmp_path / "study"
    step = BCTrainer.step

    def dies_at_six(self: BCTrainer) -> tuple[float, float]:
        if self.iteration == 6:  # after the checkpoint at 4: a kill mid-BC of the first trial
            raise KeyboardInterrupt
        return step(self)

    monkeypatch.setattr(BCTrainer, "step", dies_at_six)
    with pytest.raises(KeyboardInterrupt):
        run_study(options(config, out))
    monkeypatch.setattr(BCTrainer, "step", step)
    assert not list((out / "archs").glob("*/seed0/result.json"))
    run_study(options(config, out))
    assert _results(out) == _results(finished)
    for slug in _results(out):
        a = torch.load(out / "archs" / slug / "seed0" / "bc" / "agent.pt", weights_only=True)
        b = torch.load(finished / "archs" / slug / "seed0" / "bc" / "agent.pt", weights_only=True)
        assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"])


def test_every_architecture_is_scored_on_the_same_episodes(config: Path, finished: Path) -> None:
    results = _results(finished)
    ids = {tuple(r["episode_ids"]) for r in results.values()}
    assert len(ids) == 1 and len(next(iter(ids))) == 3
    # a trial scored on other episodes is refused when the report is built
    victim = next(iter(sorted((finished / "archs").glob("*/seed0/result.json"))))
    saved = victim.read_text()
    tampered = json.loads(saved)
    tampered["episode_ids"] = ["other"] * 3
    victim.write_text(json.dumps(tampered))
    try:
        with pytest.raises(ConfigError, match="different episodes"):
            run_study(options(config, finished, report_only=True))
    finally:
        victim.write_text(saved)


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_a_study_folder_made_with_another_config_is_refused(config: Path, finished: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({**TINY, "retrain": {**TINY["retrain"], "max_steps": 31}}))
    code = main(["rank", "--config", str(other), "--out", str(finished), "--archs", "0", "--episodes", "3",
                 "--heldout", "4", "--report-only"])
    assert code != 0 and "made with another config" in _one_line_error(capsys)


def test_an_architecture_of_another_space_and_too_many_archs_are_refused(
        config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    search = tmp_path / "l-search"
    search.mkdir()
    save_architecture(Architecture.from_indices("L", (0,) * 7, 4, 32), search / "architecture.json", feature_dim=32)
    code = main(["rank", "--config", str(config), "--out", str(tmp_path / "s1"), "--search", str(search)])
    assert code != 0 and "space L" in _one_line_error(capsys)
    code = main(["rank", "--config", str(config), "--out", str(tmp_path / "s2"), "--archs", "700"])
    assert code != 0 and "holds 625 architectures" in _one_line_error(capsys)
    assert not (tmp_path / "s2" / "archs").exists()
