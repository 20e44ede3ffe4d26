"""Bad inputs that used to end in a traceback or be accepted silently (issue 15, items 4, 5, 7, 8 and 9):
each is now one line on stderr, naming the file and what is wrong, with exit status 2."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from autonav.cli import main
from autonav.errors import ArchitectureError, ConfigError
from autonav.experiment import ExperimentConfig, load_experiment_config
from autonav.search_space import architecture_to_dict, baseline_architecture, load_architecture
from stand_ins import save_tiny_agent


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


# -- item 4 and 7: config files --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\x80\x04\x95\xff\x00binary", "not a text file (expected UTF-8 YAML)"),
        (b"", "config file is empty"),
        (b"# only a comment\n", "config file is empty"),
        (b"seed: 1\nseed: 2\n", "key 'seed' is given twice (lines 1 and 2)"),
        (b"seed: 1\nauxiliary:\n  lr: 0.1\n  iterations: 3\n  lr: 0.2\n", "key 'lr' is given twice (lines 3 and 5)"),
        (b"a: " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
    ],
    ids=["binary", "empty", "comment-only", "duplicate", "nested-duplicate", "deep"],
)
def test_unusable_config_files_are_one_line(tmp_path, capsys, content, message) -> None:
    config = tmp_path / "bad.yaml"
    config.write_bytes(content)
    assert main(["search", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    err = one_line_error(capsys)
    assert f"{config}: " in err and message in err
    assert not (tmp_path / "out").exists()


def test_an_explicit_empty_mapping_still_means_every_default(tmp_path) -> None:
    config = tmp_path / "defaults.yaml"
    config.write_text("{}\n")
    assert load_experiment_config(config) == ExperimentConfig()
    anchors = tmp_path / "anchors.yaml"  # a merge key is not a duplicate
    anchors.write_text("demos: &d {episodes: 10}\nsearch:\n  iterations: 5\n")
    assert load_experiment_config(anchors).search.iterations == 5
    with pytest.raises(ConfigError, match="demos.episodes"):
        (tmp_path / "wrong.yaml").write_text("demos: {episodes: ten}\n")
        load_experiment_config(tmp_path / "wrong.yaml")


# -- item 5 and 9: architecture files ------------------------------------------------------------------------------


def arch_file(tmp_path: Path, name: str, **changes: object) -> Path:
    document = architecture_to_dict(baseline_architecture(4, 32))
    document.update(changes)
    path = tmp_path / name
    path.write_text(json.dumps(document))
    return path


def test_a_deeply_nested_architecture_file_is_one_line(tmp_path, capsys) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text('{"provenance": ' + "[" * 100_000 + "]" * 100_000 + "}")
    assert main(["export", "--check", str(deep)]) == 2
    assert f"{deep}: JSON nested too deeply" in one_line_error(capsys)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"arch_string": "S:c5-c3-c3-c3"}, "arch_string: 'S:c5-c3-c3-c3' contradicts space and ops (S:c7-c3-c3-c3)"),
        ({"arch_string": "L:s3e6-id-c1-p3-s5e3-s7e6-id"}, "arch_string: 'L:s3e6-id-c1-p3-s5e3-s7e6-id' contradicts"),
        ({"arch_string": "S:zz"}, "arch_string: "),
        ({"ops_typo": ["conv5x5"]}, "ops_typo: unknown field (known: format, format_version, arch_string"),
    ],
    ids=["arch-string-ops", "arch-string-space", "arch-string-garbage", "unknown-field"],
)
def test_contradictory_or_unknown_architecture_fields_are_refused(tmp_path, capsys, changes, message) -> None:
    path = arch_file(tmp_path, "a.json", **changes)
    assert main(["export", "--check", str(path)]) == 2
    err = one_line_error(capsys)
    assert f"{path}: " in err and message in err


def test_layers_that_contradict_ops_are_refused(tmp_path) -> None:
    document = architecture_to_dict(baseline_architecture(4, 32))
    document["layers"][0]["op"] = "conv5x5"  # a hand edit of the table, ops left alone
    path = tmp_path / "layers.json"
    path.write_text(json.dumps(document))
    with pytest.raises(ArchitectureError, match=r"layers\[0\]: conv1=conv5x5 contradicts space and ops, which give "
                                                r"conv1=conv7x7"):
        load_architecture(path)
    document["layers"][0]["op"] = "conv7x7"
    document["layers"] = document["layers"][:-1]
    path.write_text(json.dumps(document))
    with pytest.raises(ArchitectureError, match=r"layers\[\d\]: no layer contradicts"):
        load_architecture(path)


def test_a_consistent_file_and_a_minimal_one_still_load(tmp_path) -> None:
    assert load_architecture(arch_file(tmp_path, "full.json")).to_string() == "S:c7-c3-c3-c3"
    minimal = tmp_path / "minimal.json"
    minimal.write_text('{"format_version": 1, "space": "S", "ops": ["conv7x7", "conv3x3", "conv3x3", "conv3x3"], '
                       '"in_channels": 4, "image_size": 32}')
    assert load_architecture(minimal).to_string() == "S:c7-c3-c3-c3"


# -- item 8: empty episode lists and zero episodes per scene -----------------------------------------------------


def empty_episode_file(tmp_path: Path) -> Path:
    path = tmp_path / "empty.json.gz"
    path.write_bytes(gzip.compress(json.dumps({"episodes": []}).encode()))
    return path


def test_an_empty_episode_list_is_refused_by_check_and_by_eval(tmp_path, capsys) -> None:
    empty = empty_episode_file(tmp_path)
    assert main(["episodes", "--check", str(empty)]) == 2
    assert f"{empty}: holds no episodes" in one_line_error(capsys)
    out = tmp_path / "r.json"
    agent = save_tiny_agent(tmp_path / "agent.pt")
    assert main(["eval", "--checkpoint", str(agent), "--episodes-file", str(empty), "--out", str(out), "--workers", "0",
                 "--no-progress"]) == 2
    assert f"{empty}: holds no episodes" in one_line_error(capsys)
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["episodes", "--out", "{tmp}/e.json.gz", "--episodes-per-scene", "0"],
        ["episodes", "--out", "{tmp}/e.json.gz", "--scene-offset", "-1"],
        ["episodes", "--out", "{tmp}/e.json.gz", "--num", "0"],
        ["episodes", "--out", "{tmp}/e.json.gz", "--split", "test", "--scene-offset", "10000"],
    ],
    ids=["zero-per-scene", "negative-offset", "zero-episodes", "offset-past-split"],
)
def test_episode_generation_options_are_checked(tmp_path, capsys, argv) -> None:
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = one_line_error(capsys)
    assert any(flag in err for flag in ("--episodes-per-scene", "--scene-offset", "--num", "scene offset 10000"))
    assert not (tmp_path / "e.json.gz").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--episodes-per-scene", "0"], "--episodes-per-scene: expected >= 1"),
        (["--scene-offset", "-2"], "--scene-offset: expected >= 0"),
        (["--episodes-file", "{tmp}/x.json.gz", "--scene-offset", "3"], "only for generated episodes"),
    ],
    ids=["zero-per-scene", "negative-offset", "offset-with-file"],
)
def test_eval_episode_options_are_checked(tmp_path, capsys, extra, message) -> None:
    argv = ["eval", "--checkpoint", str(tmp_path / "agent.pt"), "--out", str(tmp_path / "r.json"), "--no-progress"]
    assert main(argv + [a.replace("{tmp}", str(tmp_path)) for a in extra]) == 2
    assert message in one_line_error(capsys)
