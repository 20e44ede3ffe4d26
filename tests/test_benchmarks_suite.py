"""benchmarks/ as a suite (issue 26): an index, folders by purpose, and no imports between scripts and tests."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("evidence", "speed", "tools")
SCRIPTS = sorted((REPO / "benchmarks").rglob("*.py"))


def _imports(path: Path) -> list[str]:
    """Every module ``path`` imports, at any depth of the file."""
    found: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            found.append("." * node.level + (node.module or ""))
    return found


def test_every_script_sits_in_a_purpose_folder_and_the_index() -> None:
    index = (REPO / "benchmarks" / "README.md").read_text(encoding="utf-8")
    for path in SCRIPTS:
        rel = path.relative_to(REPO / "benchmarks")
        assert len(rel.parts) == 2 and rel.parts[0] in FOLDERS, f"{rel}: put it in one of {FOLDERS}"
        assert f"`{rel.name}`" in index, f"benchmarks/README.md does not list {rel}"


def test_scripts_import_only_the_package() -> None:
    """No ``sys.path`` edits, no script importing another script or the tests (shared code is autonav.bench)."""
    stems = {p.stem for p in SCRIPTS}
    for path in SCRIPTS:
        rel = path.relative_to(REPO).as_posix()
        assert "sys.path" not in path.read_text(encoding="utf-8"), f"{rel} edits sys.path"
        bad = [m for m in _imports(path) if m.startswith(".") or m.split(".")[0] in stems | {"tests", "benchmarks"}
               or m.split(".")[0].startswith("test_")]
        assert not bad, f"{rel} imports {bad}"


def test_tests_import_no_script() -> None:
    for path in sorted(p for p in (REPO / "tests").glob("*.py") if p.name != Path(__file__).name):
        text = path.read_text(encoding="utf-8")
        assert not any(m.split(".")[0] == "benchmarks" for m in _imports(path)), path.name
        assert "spec_from_file_location" not in text or "benchmarks" not in text, f"{path.name} loads a script"


@pytest.mark.slow
@pytest.mark.parametrize("script", [p.relative_to(REPO).as_posix() for p in SCRIPTS])
def test_help_runs_from_anywhere(script: str, tmp_path: Path) -> None:
    """``python benchmarks/<folder>/<name>.py --help`` from another working directory: nothing is relative."""
    done = subprocess.run([sys.executable, str(REPO / script), "--help"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0 and "usage:" in done.stdout, done.stderr[-2000:]


def _records(spl: list[float], ids: list[str] | None = None) -> list[dict]:
    return [{"episode_id": i, "spl": s} for i, s in zip(ids or [str(k) for k in range(len(spl))], spl)]


def test_compare_pairs_stages_agents_and_another_run(tmp_path: Path) -> None:
    """The merged runner's paired differences (what navigation_quality.py printed): stage against stage,
    agent against blind and baseline, and this run against ``--versus OTHER_OUT``."""
    import json

    from autonav.bench.compare import paired_rows, read_versus, versus_rows
    from autonav.errors import ConfigError

    results = {"baseline": {"bc": {0: _records([0.5, 0.7])}, "ppo": {0: _records([0.6, 0.9])}},
               "blind": {"bc": {0: _records([0.1, 0.2])}}}
    rows = paired_rows(results)
    assert "| baseline: ppo - bc | 2 | 0.150 ± " in rows[0]
    assert any(r.startswith("| baseline - blind after bc | 2 | 0.450") for r in rows)
    (tmp_path / "results.json").write_text(json.dumps({"results": {"baseline": {"bc": {"0": _records([0.4, 0.4])}}}}))
    other = read_versus(tmp_path)
    assert versus_rows(results, other, tmp_path)[0].startswith(f"| baseline after bc: this run - {tmp_path} | 2 | 0.200")
    other["baseline"]["bc"][0] = _records([0.4, 0.4], ["x", "y"])
    with pytest.raises(ConfigError, match="scored on other episodes"):
        versus_rows(results, other, tmp_path)
    with pytest.raises(ConfigError, match="--versus needs a finished compare run"):
        read_versus(tmp_path / "nothing")


def test_compare_agents_filter_names_the_known_rows() -> None:
    import argparse

    from autonav.bench.compare import entries
    from autonav.errors import ConfigError

    args = argparse.Namespace(arch_s=None, arch_l=None, no_random=False, no_blind=False, random_seed=0,
                              agents="baseline,blind")
    assert [e.slug for e in entries(args, (32, 32))] == ["baseline", "blind"]
    args.agents = "baseline,searched-S"
    with pytest.raises(ConfigError, match="unknown or unavailable agent 'searched-S'"):
        entries(args, (32, 32))
