"""`autonav retrain` on a tiny config: the three stages through the CLI, --stages subsets and --resume, the
encoder staying bitwise frozen through BC and PPO, the blind control, exact BC resume, and the CLI errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from autonav.cli import main
from autonav.config import from_dict
from autonav.policy import Demonstration
from autonav.policy.demos import DemoSet
from autonav.retrain import BCTrainer, RetrainBCConfig, load_agent, parse_stages
from autonav.retrain.stages import run_retrain
from autonav.experiment import ExperimentConfig
from autonav.search_space import (
    Architecture,
    baseline_architecture,
    build_supernet,
    save_architecture,
)
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from stand_ins import TINY_CONFIG, TINY_SEARCH

pytestmark = pytest.mark.slow  # whole retrains: skipped by scripts/test.sh --fast

TINY = {**TINY_SEARCH, "retrain": yaml.safe_load(TINY_CONFIG.read_text())["retrain"]}
"""TINY_SEARCH plus the tiny retrain budget of ``tests/data/tiny.yaml`` (which ray_fault.py also reads)."""


def retrain(config: Path, arch: Path, out: Path, *extra: str) -> int:
    return main(["retrain", "--arch", str(arch), "--config", str(config), "--out", str(out), "--no-progress", *extra])


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("retrain")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    arch = root / "baseline.json"
    save_architecture(baseline_architecture(4, 32), arch, feature_dim=32)
    return {"root": root, "config": config, "arch": arch, "out": root / "run"}


@pytest.fixture(scope="module")
def trained(files: dict[str, Path]) -> dict[str, Path]:
    """`--stages aux,bc`, then `--stages ppo` on the same folder: all three stages through the CLI."""
    out = files["out"]
    assert retrain(files["config"], files["arch"], out, "--stages", "aux,bc") == 0
    assert (out / "bc" / "agent.pt").is_file() and not (out / "ppo").exists()
    assert load_agent(out / "agent.pt").stage == "bc"
    shutil.copyfile(out / "bc" / "agent.pt", files["root"] / "bc_agent_copy.pt")
    assert retrain(files["config"], files["arch"], out, "--stages", "ppo") == 0
    return files


def test_three_stages_write_the_documented_files(trained: dict[str, Path]) -> None:
    out = trained["out"]
    for name in ("config.yaml", "run.json", "architecture.json", "val_episodes.json.gz", "aux/encoder.pt",
                 "bc/checkpoint.pt", "bc/features.pt", "bc/validation.json", "ppo/validation.json",
                 "ppo/checkpoints/ppo_last.pt", "ppo/agent.pt", "ppo/best/agent.pt", "ppo/last/agent.pt", "agent.pt",
                 "retrain_summary.json"):
        assert (out / name).is_file(), name
    for stage in ("aux", "bc", "ppo"):
        assert any((out / stage / "tb").iterdir()), f"{stage} has no TensorBoard log"
    raw = torch.load(out / "agent.pt", map_location="cpu", weights_only=True)  # plain data and tensors only
    assert raw["format"] == "autonav-agent" and raw["stage"] == "ppo" and raw["channels"] == ["rgb", "depth"]
    assert raw["architecture"]["arch_string"] == "S:c7-c3-c3-c3" and raw["feature_dim"] == 32
    # agent.pt stores the task spec it needs to be evaluated (format 2), not the whole config tree
    assert raw["hidden_size"] == 16 and raw["config"]["max_steps"] == 40 and "retrain" not in raw["config"]
    agent = load_agent(out / "agent.pt")
    assert agent.provenance["ppo_steps"] == 64 and not agent.blind


def test_encoder_stays_bitwise_frozen_through_bc_and_ppo(trained: dict[str, Path]) -> None:
    out = trained["out"]
    stage1 = load_checkpoint(out / "aux" / "encoder.pt")["model"]
    after_bc = load_checkpoint(out / "bc" / "agent.pt")
    after_ppo = load_checkpoint(out / "ppo" / "last" / "agent.pt")  # ppo/agent.pt may be the best: update 0
    assert same_state(stage1, after_bc["encoder"])
    assert same_state(stage1, after_ppo["encoder"])
    assert not same_state(after_bc["policy"], after_ppo["policy"]), "PPO did not update the policy"


def test_a_second_retrain_with_the_same_config_and_seed_is_bitwise_equal(trained: dict[str, Path]) -> None:
    out = trained["root"] / "again"
    assert retrain(trained["config"], trained["arch"], out, "--stages", "aux,bc") == 0
    assert retrain(trained["config"], trained["arch"], out, "--stages", "ppo") == 0
    for name in ("aux/encoder.pt", "bc/agent.pt", "ppo/last/agent.pt", "agent.pt"):
        first, second = load_checkpoint(trained["out"] / name), load_checkpoint(out / name)
        for part in ("model",) if name.startswith("aux") else ("encoder", "policy"):
            assert same_state(first[part], second[part]), f"{name}: {part} differs between two identical retrains"


def test_each_stage_starts_from_the_same_threads_and_global_rng(files: dict[str, Path], tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """Item 7: a stage must not inherit what the stage before it left (PPO's workers lower the thread count),
    or one retrain of a seed differs from another depending on what ran before it in the process."""
    from autonav.retrain.stages import Retrain
    from autonav.utils.threads import plan_threads

    seen: dict[str, tuple[int, float]] = {}

    def stub(name: str):
        def stage(self: Retrain) -> dict:
            seen[name] = (torch.get_num_threads(), float(torch.rand(())))
            torch.set_num_threads(1)  # as a stage with env workers does
            torch.rand(5)  # and it draws from the global RNG
            return {}
        return stage

    for name in ("aux", "bc"):
        monkeypatch.setattr(Retrain, f"stage_{name}", stub(name))
    before = torch.get_num_threads()
    try:
        run_retrain(baseline_architecture(4, 32), from_dict(ExperimentConfig, TINY), tmp_path / "out", stages=["aux", "bc"],
                    progress=False)
        after = torch.get_num_threads()
    finally:
        torch.set_num_threads(before)
    assert seen["aux"] == seen["bc"] and seen["aux"][0] == plan_threads(1)
    assert after == before


def test_complete_stages_need_resume_and_are_then_skipped(trained: dict[str, Path], capsys) -> None:
    files = trained
    assert retrain(files["config"], files["arch"], files["out"]) == 2
    assert "already complete; pass --resume" in one_line_error(capsys)
    before = (files["out"] / "agent.pt").read_bytes()
    assert retrain(files["config"], files["arch"], files["out"], "--resume", "--stages", "aux,bc,ppo") == 0
    assert "skipped, complete: aux,bc,ppo" in capsys.readouterr().out
    assert (files["out"] / "agent.pt").read_bytes() == before

    # The folder remembers its config and flags.
    other = files["root"] / "other.yaml"
    other.write_text(yaml.safe_dump({**TINY, "seed": 4}))
    assert retrain(other, files["arch"], files["out"], "--resume") == 2
    assert "started with another config" in one_line_error(capsys)
    assert retrain(files["config"], files["arch"], files["out"], "--resume", "--stages", "bc,ppo", "--blind") == 2
    assert "started with blind=False" in one_line_error(capsys)


def test_interrupted_bc_needs_resume_and_resumes_to_the_same_agent(trained: dict[str, Path], capsys) -> None:
    files = trained
    out = files["root"] / "interrupted"
    shutil.copytree(files["out"], out, ignore=shutil.ignore_patterns("ppo"))
    for name in ("agent.pt", "bc/agent.pt"):  # killed after the last checkpoint, before the agent was written
        (out / name).unlink()
    assert retrain(files["config"], files["arch"], out, "--stages", "bc") == 2
    assert "stage bc was interrupted; pass --resume" in one_line_error(capsys)
    assert retrain(files["config"], files["arch"], out, "--stages", "bc", "--resume") == 0
    reference = load_checkpoint(files["root"] / "bc_agent_copy.pt")
    resumed = load_checkpoint(out / "bc" / "agent.pt")
    assert same_state(reference["policy"], resumed["policy"])


def test_blind_agent_sees_a_constant_feature(trained: dict[str, Path]) -> None:
    files = trained
    out = files["root"] / "blind"
    # Reuses the first run's frames and demonstrations; the default stages of a blind agent are bc,ppo.
    assert retrain(files["config"], files["arch"], out, "--blind", "--data-dir", str(files["out"] / "data"),
                   "--stages", "bc,ppo") == 0
    assert not (out / "aux").exists()
    features = load_checkpoint(out / "bc" / "features.pt")["demos"]
    rows = torch.cat([d["observation"] for d in features])
    assert torch.equal(rows, rows[:1].expand_as(rows))
    agent = load_agent(out / "agent.pt")
    assert agent.blind and agent.stage == "ppo"


def test_later_stages_without_earlier_outputs_are_refused(files: dict[str, Path], capsys) -> None:
    fresh = files["root"] / "fresh"
    assert retrain(files["config"], files["arch"], fresh, "--stages", "ppo") == 2
    assert "run --stages bc first" in one_line_error(capsys)
    assert retrain(files["config"], files["arch"], fresh, "--stages", "bc,ppo") == 2
    assert "run --stages aux first" in one_line_error(capsys)
    assert not fresh.exists()  # a refused call leaves nothing behind


def test_inherit_supernet_copies_the_chosen_paths(trained: dict[str, Path]) -> None:
    files = trained
    search_run = files["root"] / "search"
    torch.manual_seed(5)
    supernet = build_supernet("S", 4, 32, 32)
    save_checkpoint(search_run / "stage1" / "encoder.pt", {"model": supernet.state_dict()})
    out = files["root"] / "inherit"
    assert retrain(files["config"], files["arch"], out, "--inherit-supernet", str(search_run), "--stages", "bc",
                   "--data-dir", str(files["out"] / "data")) == 0
    expected = supernet.extract(baseline_architecture(4, 32)).state_dict()
    agent = load_checkpoint(out / "bc" / "agent.pt")
    assert same_state(expected, agent["encoder"]) and "supernet" in agent["provenance"]["encoder_source"]


def test_bc_resume_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    demos = []
    for length in (7, 12, 5, 9):
        label = rng.random((length, 3)).astype(np.float32)
        demos.append(Demonstration(observation=rng.normal(size=(length, 6)).astype(np.float32),
                                   goal=rng.normal(size=(length, 2)).astype(np.float32),
                                   action=rng.integers(0, 3, length), label=label / label.sum(1, keepdims=True)))
    demo_set = DemoSet(demos, np.zeros(len(demos), dtype=np.int64))

    def run(out: Path, kill_at: int | None = None) -> dict:
        from autonav.retrain.agent import new_policy

        cfg = RetrainBCConfig(iterations=10, chunk_len=4, lanes=2, checkpoint_every=3, log_every=1)
        trainer = BCTrainer(new_policy(6, 8, seed=1), demo_set, cfg, 1, out, progress=False)
        if kill_at is not None:
            step = trainer.step

            def dying_step() -> tuple[float, float]:
                if trainer.iteration == kill_at:
                    raise KeyboardInterrupt
                return step()

            trainer.step = dying_step  # type: ignore[method-assign]
            with pytest.raises(KeyboardInterrupt):
                trainer.run(resume=True)
            return {}
        return trainer.run(resume=True).policy.state_dict()

    straight = run(tmp_path / "a")
    run(tmp_path / "b", kill_at=7)  # killed during update 8, after the checkpoint at 6 (the lr decays over all 10)
    assert same_state(straight, run(tmp_path / "b"))


def test_inflection_weighting_reweights_the_turns_and_nothing_else(tmp_path: Path) -> None:
    from autonav.policy import inflection_coefficient
    from autonav.retrain.agent import new_policy

    rng = np.random.default_rng(0)
    actions = np.array([0, 0, 0, 1, 1, 0, 0, 0, 2, 0, 0, 0])  # mostly "keep going forward"
    label = np.eye(3, dtype=np.float32)[actions]
    demos = [Demonstration(observation=rng.normal(size=(12, 6)).astype(np.float32),
                           goal=rng.normal(size=(12, 2)).astype(np.float32), action=actions, label=label)] * 3
    demo_set = DemoSet(demos, np.zeros(3, dtype=np.int64))

    def trained(weighting: bool, out: Path) -> BCTrainer:
        cfg = RetrainBCConfig(iterations=2, chunk_len=4, lanes=2, log_every=1, inflection_weighting=weighting)
        trainer = BCTrainer(new_policy(6, 8, seed=1), demo_set, cfg, 1, out, progress=False)
        trainer.run(resume=False)
        return trainer

    plain, weighted = trained(False, tmp_path / "plain"), trained(True, tmp_path / "weighted")
    # start, 0->1, 1->0, 0->2, 2->0: 5 inflections in 12 steps
    assert plain.inflection_coefficient is None
    assert weighted.inflection_coefficient == pytest.approx(inflection_coefficient(demos)) == pytest.approx(12 / 5)
    assert not same_state(plain.policy.state_dict(), weighted.policy.state_dict())


def test_linear_lr_decay_falls_to_zero_over_the_iterations(tmp_path: Path) -> None:
    from autonav.retrain.agent import new_policy

    rng = np.random.default_rng(0)
    demos = [Demonstration(observation=rng.normal(size=(12, 6)).astype(np.float32),
                           goal=rng.normal(size=(12, 2)).astype(np.float32), action=np.zeros(12, dtype=np.int64),
                           label=np.zeros(12, dtype=np.int64))] * 2
    seen: dict[str, list[float]] = {}
    for decay in ("linear", "constant"):
        cfg = RetrainBCConfig(iterations=4, chunk_len=4, lanes=2, log_every=1, lr=1e-3, lr_decay=decay)
        trainer = BCTrainer(new_policy(6, 8, seed=1), DemoSet(demos, np.zeros(2, dtype=np.int64)), cfg, 1,
                            tmp_path / decay, progress=False)
        seen[decay] = []
        for _ in range(cfg.iterations):
            trainer.step()
            seen[decay].append(trainer.optimizer.param_groups[0]["lr"])
            trainer.iteration += 1
    assert seen["linear"] == pytest.approx([1e-3, 0.75e-3, 0.5e-3, 0.25e-3])
    assert seen["constant"] == pytest.approx([1e-3] * 4)


def test_blocked_weight_reweights_blocked_steps_and_nothing_else(tmp_path: Path) -> None:
    from autonav.retrain.agent import new_policy

    rng = np.random.default_rng(0)
    actions = np.array([0, 0, 0, 1, 1, 0, 0, 0, 2, 0, 0, 0])
    label = np.eye(3, dtype=np.float32)[actions]
    observation = rng.normal(size=(12, 6)).astype(np.float32)
    moving = rng.normal(size=(12, 2)).astype(np.float32)  # every step changes the reading: nothing blocked
    stuck = moving.copy()
    stuck[2] = stuck[1]  # the forward at step 1 did not move the agent

    def trained(goal: np.ndarray, weight: float, out: Path) -> dict:
        demos = [Demonstration(observation=observation, goal=goal, action=actions, label=label)] * 3
        cfg = RetrainBCConfig(iterations=2, chunk_len=4, lanes=2, log_every=1, blocked_weight=weight)
        trainer = BCTrainer(new_policy(6, 8, seed=1), DemoSet(demos, np.zeros(3, dtype=np.int64)), cfg, 1, out,
                            progress=False)
        return trainer.run(resume=False).policy.state_dict()

    assert same_state(trained(moving, 1.0, tmp_path / "a"), trained(moving, 10.0, tmp_path / "b"))
    assert not same_state(trained(stuck, 1.0, tmp_path / "c"), trained(stuck, 10.0, tmp_path / "d"))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"retrain": {"bc": {"iterationz": 3}}}, "retrain.bc.iterationz: unknown key"),
        ({"retrain": {"ppo": {"num_envs": 0}}}, "num_envs: expected >= 1"),
        ({"retrain": {"ppo": {"clip_coef": "wide"}}}, "retrain.ppo.clip_coef: expected float"),
        ({"retrain": {"validation": {"bands": ["extreme"]}}}, "validation.bands[0]: unknown difficulty band 'extreme'"),
        ({"retrain": {"temperature": -0.5}}, "retrain.temperature: expected a value in [0, 10], got -0.5"),
        ({"retrain": {"bc": {"blocked_weight": 0.5}}}, "blocked_weight: expected a value in [1, 1000]"),
        ({"retrain": {"bc": {"lr_decay": "cosine"}}}, "lr_decay: expected one of ['linear', 'constant']"),
        ({"retrain": {"ppo": {"num_envs": 3, "env_groups": 2}}}, "retrain.ppo.env_groups: expected at most"),
    ],
)
def test_config_errors_are_one_line(files: dict[str, Path], capsys, change: dict, message: str) -> None:
    bad = files["root"] / "bad.yaml"
    bad.write_text(yaml.safe_dump({**TINY, **change}))
    assert retrain(bad, files["arch"], files["root"] / "never") == 2
    assert message in one_line_error(capsys)
    assert not (files["root"] / "never").exists()


def test_architecture_errors_are_one_line(files: dict[str, Path], capsys) -> None:
    root = files["root"]
    assert retrain(files["config"], root / "missing.json", root / "never") == 2
    assert "cannot read architecture file" in one_line_error(capsys)
    garbage = root / "garbage.json"
    garbage.write_bytes(b"\x80\x03not json")
    assert retrain(files["config"], garbage, root / "never") == 2
    assert "not valid JSON" in one_line_error(capsys)
    wrong_ops = root / "wrong_ops.json"
    wrong_ops.write_text('{"format_version": 1, "space": "S", "ops": ["conv3x3"], "in_channels": 4, "image_size": 32}')
    assert retrain(files["config"], wrong_ops, root / "never") == 2
    one_line_error(capsys)
    big = root / "big.json"
    save_architecture(Architecture("S", ("conv3x3",) * 4, 4, 64), big)
    assert retrain(files["config"], big, root / "never") == 2
    assert "image_size" in one_line_error(capsys)
    assert not (root / "never").exists()


def test_stage_flags_are_checked(capsys) -> None:
    assert parse_stages(None) == ["aux", "bc", "dagger", "ppo"]
    assert parse_stages(None, blind=True) == ["bc", "dagger", "ppo"]
    assert parse_stages("ppo, bc") == ["bc", "ppo"]
    for text, kwargs, message in (("aux,fly", {}, "unknown stage 'fly'"), ("aux", {"blind": True}, "leave out aux"),
                                  ("aux,bc", {"inherit": True}, "replaces Stage 1")):
        with pytest.raises(Exception, match=message):
            parse_stages(text, **kwargs)


@pytest.mark.parametrize("low, kept", [(0.01, "candidate"), (-0.01, "start")])
def test_ppo_hands_on_a_better_validated_policy_only_when_the_paired_gain_is_significant(
        trained: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, low: float, kept: str) -> None:
    """``ppo.keep: significant``: the best validation SPL wins only with a paired 95% CI above 0."""
    from autonav.retrain.stages import Retrain

    out = tmp_path / "run"
    shutil.copytree(trained["out"], out)
    shutil.rmtree(out / "ppo")  # aux and bc done, PPO not started
    shutil.copyfile(out / "bc" / "agent.pt", out / "agent.pt")
    calls = {"n": 0}

    def rising(self: Retrain, agent) -> dict:  # every later validation is better: the last update is the best
        calls["n"] += 1
        return {"success": 0.0, "spl": 0.1 * calls["n"], "soft_spl": 0.0}

    monkeypatch.setattr(Retrain, "validate", rising)
    monkeypatch.setattr(Retrain, "paired_gain", lambda self, a, b: {"mean": 0.05, "ci95": 0.04, "low": low,
                                                                    "high": 0.09, "n": 2})
    run_retrain(baseline_architecture(4, 32), from_dict(ExperimentConfig, TINY), out, stages=["ppo"], resume=True,
                progress=False)
    final, start = load_checkpoint(out / "ppo" / "agent.pt"), load_checkpoint(out / "bc" / "agent.pt")
    candidate = load_checkpoint(out / "ppo" / "best" / "agent.pt")
    assert not same_state(candidate["policy"], start["policy"])
    assert same_state(final["policy"], (candidate if kept == "candidate" else start)["policy"])
    record = load_agent(out / "ppo" / "agent.pt").provenance
    assert record["ppo_kept_update"] == (2 if kept == "candidate" else 0)  # 64 steps = 2 updates of 2 x 16
    assert record["ppo_gain_over_start"]["candidate_update"] == 2
