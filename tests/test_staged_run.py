"""The staged-run mechanism (:mod:`autonav.utils.staged_run`) on toy stages: status from files, the resume
rules, dependency refusals, ``--stages`` parsing, the folder checks, the per-stage reset and the summary."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch

from autonav.config import first_difference, to_dict
from autonav.errors import ConfigError, RunFolderError
from autonav.utils.json_data import json_plain as plain
from autonav.utils.run_folder import KIND_NAME, LOCK_NAME, claim_run_folder
from autonav.utils.staged_run import Need, RunKind, Stage, StagedRun, parse_stage_names


@dataclass
class ToyConfig:
    steps: int = 3
    name: str = "toy"


def difference(saved: object, config: ToyConfig) -> tuple[str, Any, Any] | None:
    return first_difference(saved, plain(to_dict(config))) if isinstance(saved, dict) else ("<root>", saved, None)


TOY = RunKind("retrain", noun="toy run", owner="this toy folder", difference=difference, summary="summary.json")


class Toy:
    """Three stages: ``a`` writes ``a/done.txt``; ``b`` (needs a) ``b/done.txt``; ``c`` (needs b) ``c/out.txt``.

    ``fail`` makes a stage write its started-marker and raise (an interrupted run)."""

    def __init__(self, out: Path, config: ToyConfig | None = None, run_info: dict | None = None) -> None:
        self.out, self.calls, self.fail = out, [], set()
        self.config = config or ToyConfig()
        self.run_info = {"flag": False} if run_info is None else run_info
        self.draws: dict[str, tuple[int, float]] = {}

    def stage(self, name: str, done: str, marker: str) -> Any:
        def run() -> dict[str, Any]:
            self.calls.append(name)
            self.draws[name] = (torch.get_num_threads(), float(torch.rand(())))
            torch.rand(7)  # a stage leaves the global RNG and the threads moved on
            torch.set_num_threads(1)
            (self.out / marker).parent.mkdir(parents=True, exist_ok=True)
            (self.out / marker).write_text("started")
            if name in self.fail:
                raise RuntimeError(f"stage {name} interrupted")
            (self.out / done).write_text("done")
            return {"stage": name, "nan": float("nan")}
        return run

    def staged(self) -> StagedRun:
        stages = [
            Stage("a", self.stage("a", "a/done.txt", "a/ckpt.txt"), done="a/done.txt", started=("a/ckpt.txt",)),
            Stage("b", self.stage("b", "b/done.txt", "b/round_01/part.txt"), done="b/done.txt",
                  started=("b/round_*/part.txt",), needs=(Need("a"),)),
            Stage("c", self.stage("c", "c/out.txt", "c/ckpt.txt"), done="c/out.txt", started=("c/ckpt.txt",),
                  needs=(Need("b", "starts from b's result", " (or pass --from)"),)),
        ]
        return StagedRun(self.out, TOY, self.config, 7, stages, run_info=self.run_info,
                         encode=lambda obj: json.loads(json.dumps(obj).replace("NaN", "null")))

    def run(self, stages: list[str] | None = None, resume: bool = False, **kwargs: Any):
        return self.staged().run(stages, resume=resume, header=lambda: {"kind": "toy"},
                                 closing=lambda result: {"ran_now": result.ran}, **kwargs)


def summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text())


def test_a_new_folder_runs_every_stage_and_writes_its_records_and_summary(tmp_path: Path) -> None:
    toy = Toy(tmp_path / "run")
    made: list[str] = []
    result = toy.run(on_new=lambda: made.append("records"))
    assert result.ran == ["a", "b", "c"] and result.skipped == [] and result.reached == "c" and result.new_folder
    assert made == ["records"] and toy.calls == ["a", "b", "c"]
    assert (toy.out / "config.yaml").is_file() and json.loads((toy.out / "run.json").read_text()) == {"flag": False}
    assert json.loads((toy.out / KIND_NAME).read_text())["kind"] == "retrain"
    saved = summary(toy.out)
    assert list(saved) == ["kind", "a", "b", "c", "stage_reached", "ran_now"]
    assert saved["b"] == {"stage": "b", "nan": None} and saved["stage_reached"] == "c"
    assert toy.staged().statuses() == {"a": "done", "b": "done", "c": "done"}


def test_status_is_done_partial_or_new_from_the_files(tmp_path: Path) -> None:
    toy = Toy(tmp_path / "run")
    staged = toy.staged()
    assert staged.statuses() == {"a": "new", "b": "new", "c": "new"} and staged.reached() is None
    (toy.out / "a").mkdir(parents=True)
    (toy.out / "a" / "ckpt.txt").write_text("")
    (toy.out / "b" / "round_03").mkdir(parents=True)
    (toy.out / "b" / "round_03" / "part.txt").write_text("")  # a glob started-marker
    assert staged.statuses() == {"a": "partial", "b": "partial", "c": "new"}
    (toy.out / "a" / "done.txt").write_text("")
    assert staged.status("a") == "done" and staged.reached() == "a"


def test_done_stages_are_refused_without_resume_and_skipped_with_it(tmp_path: Path) -> None:
    toy = Toy(tmp_path / "run")
    toy.run(["a", "b"])
    with pytest.raises(ConfigError, match=r"stage a is already complete; pass --resume to skip it, or choose another"):
        toy.run()
    toy.calls.clear()
    result = toy.run(resume=True)
    assert result.ran == ["c"] and result.skipped == ["a", "b"] and toy.calls == ["c"]
    saved = summary(toy.out)
    assert saved["a"]["stage"] == "a" and saved["c"]["stage"] == "c"  # the skipped stages keep their entries
    assert saved["ran_now"] == ["c"]


def test_an_interrupted_stage_is_refused_without_resume_and_continued_with_it(tmp_path: Path) -> None:
    toy = Toy(tmp_path / "run")
    toy.fail = {"b"}
    with pytest.raises(RuntimeError, match="stage b interrupted"):
        toy.run()
    assert summary(toy.out)["a"]["stage"] == "a"  # written after each stage, before the failure
    assert toy.staged().statuses() == {"a": "done", "b": "partial", "c": "new"}
    toy.fail = set()
    with pytest.raises(ConfigError, match="stage b was interrupted; pass --resume to continue it"):
        toy.run(["b", "c"])
    result = toy.run(["b", "c"], resume=True)
    assert result.ran == ["b", "c"] and result.reached == "c"


def test_a_stage_whose_input_is_neither_requested_nor_done_is_refused_before_the_folder_is_touched(
        tmp_path: Path) -> None:
    out = tmp_path / "run"
    toy = Toy(out)
    with pytest.raises(ConfigError) as err:
        toy.run(["b"])
    assert str(err.value) == f"{out / 'a' / 'done.txt'}: stage b needs stage a; run --stages a first"
    assert not out.exists() and toy.calls == []  # the claim's own files went with the refusal
    with pytest.raises(ConfigError) as err:
        toy.run(["a", "c"])
    assert str(err.value) == (f"{out / 'b' / 'done.txt'}: stage c starts from b's result; run --stages b first "
                              "(or pass --from)")
    assert toy.run(["a", "b"]).ran == ["a", "b"]
    assert toy.run(["c"]).ran == ["c"]  # its input is done now


def test_stage_names_parse_in_declaration_order_with_one_line_refusals() -> None:
    known = ("a", "b", "c")
    assert parse_stage_names(None, known) == ["a", "b", "c"]
    assert parse_stage_names("c, a", known) == ["a", "c"]
    assert parse_stage_names(None, known, excluded={"a": "no a here"}) == ["b", "c"]
    with pytest.raises(ConfigError, match=r"^--stages: unknown stage 'x' for the toy \(known: a,b,c\)$"):
        parse_stage_names("a,x", known, owner=" for the toy")
    with pytest.raises(ConfigError, match=r"unknown stage ' , '"):
        parse_stage_names(" , ", known)
    with pytest.raises(ConfigError, match="^no a here$"):
        parse_stage_names("a,b", known, excluded={"a": "no a here"})


def test_an_unknown_stage_is_refused_by_the_run(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"unknown stage 'z' \(known: a,b,c\)"):
        Toy(tmp_path / "run").run(["a", "z"])
    assert not (tmp_path / "run").exists()


def test_a_folder_started_with_another_config_flags_or_nothing_of_ours_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    Toy(out).run(["a"])
    with pytest.raises(ConfigError, match=r"config.yaml: this toy folder was started with another config "
                                          r"\(steps: 3 there, 4 now\); use another --out"):
        Toy(out, ToyConfig(steps=4)).run(["b"], resume=True)
    with pytest.raises(ConfigError, match=r"run.json: this toy folder was started with flag=False, not True"):
        Toy(out, run_info={"flag": True}).run(["b"], resume=True)
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "config.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="holds no autonav run"):  # the claim refuses it first
        Toy(foreign).run()
    with claim_run_folder(foreign / "sub", "retrain"):  # a command's claim: the run re-enters it
        (foreign / "sub" / "stray.txt").write_text("")
        with pytest.raises(ConfigError, match=r"folder is not empty and holds no toy run; choose another --out"):
            Toy(foreign / "sub").run()


def test_the_run_claims_its_folder_and_re_enters_a_claim_of_its_own_kind(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with claim_run_folder(out, "retrain"):
        assert Toy(out).run(["a"]).ran == ["a"]
        assert (out / LOCK_NAME).is_file()
    with claim_run_folder(out, "retrain"):
        with pytest.raises(RunFolderError, match="holds it for a retrain run, not a search run"):
            with claim_run_folder(out, "search"):
                pass
    with claim_run_folder(out, "retrain"):  # released after the run: claimable again
        pass


def test_each_stage_starts_from_the_same_threads_and_seeded_global_rng(tmp_path: Path) -> None:
    toy = Toy(tmp_path / "run")
    before = torch.get_num_threads()
    try:
        toy.run()
    finally:
        torch.set_num_threads(before)
    assert len({toy.draws[s] for s in "abc"}) == 1, toy.draws  # same thread count and the same first draw
    torch.manual_seed(7)
    assert toy.draws["a"][1] == float(torch.rand(()))


def test_a_kind_that_re_enters_done_stages_and_refuses_a_reopened_folder_without_resume(tmp_path: Path) -> None:
    kind = RunKind("search", noun="toy search", owner="the toy search in this folder", difference=difference,
                   summary="summary.json", stage_entries=False, reopen_needs_resume=True, rewrite_config=True,
                   skip_done=False, isolate_stages=False)
    out = tmp_path / "search"
    calls: list[str] = []

    def stage(name: str) -> Stage:
        def run() -> None:
            calls.append(name)
            (out / f"{name}.txt").write_text("")
        return Stage(name, run, done=f"{name}.txt")

    def make() -> StagedRun:
        return StagedRun(out, kind, ToyConfig(), 3, [stage("one"), stage("two")])

    make().run(closing=lambda result: {"whole": True})
    assert summary(out) == {"whole": True} and not (out / "run.json").exists()
    with pytest.raises(ConfigError, match="holds an earlier toy search; pass --resume to continue it"):
        make().run()
    (out / "config.yaml").write_text("steps: 3\nname: toy\nextra: 1\n")
    with pytest.raises(ConfigError, match=r"the toy search in this folder was started with another config"):
        make().run(resume=True)
    (out / "config.yaml").write_text("steps: 3\nname: toy\n")
    result = make().run(resume=True, closing=lambda result: {"again": True})
    assert result.ran == ["one", "two"] and calls == ["one", "two", "one", "two"]
    assert summary(out) == {"again": True}  # written whole, not merged
    assert (out / "config.yaml").read_text() == "steps: 3\nname: toy\n"  # rewritten as the config says


def test_declarations_are_checked() -> None:
    with pytest.raises(ValueError, match="declared twice"):
        StagedRun("x", TOY, ToyConfig(), 0, [Stage("a", lambda: None, "a"), Stage("a", lambda: None, "b")])
    with pytest.raises(ValueError, match="undeclared stage 'q'"):
        StagedRun("x", TOY, ToyConfig(), 0, [Stage("a", lambda: None, "a", needs=(Need("q"),))])
