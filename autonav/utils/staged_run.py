"""One mechanism for runs made of stages: `autonav search`, `autonav retrain` and its topological agent.

A run kind declares its stages as data, each with the file whose existence means it is complete, the files
that mean it was started and interrupted, the stages it needs complete and the function that runs it::

    run = StagedRun(out, RETRAIN, config, seed, run_info=..., stages=[
        Stage("aux", self.stage_aux, done="aux/encoder.pt", started=("aux/checkpoint.pt",)),
        Stage("bc", self.stage_bc, done="bc/agent.pt", started=("bc/checkpoint.pt",),
              needs=(Need("aux", "needs Stage 1's encoder"),)),
        ...])
    result = run.run(requested, resume=resume, on_new=write_records, header=..., closing=...)

and the mechanism owns the rest, the same for every kind:

* the folder: claimed for the run (:func:`autonav.utils.run_folder.claim_run_folder`, re-entered when the
  command claimed it already); a folder with a ``config.yaml`` must have been started with this config
  (the kind's ``difference``, e.g. :func:`autonav.experiment.config_difference`) and, where the kind
  keeps one, the same ``run.json``; a non-empty folder with neither is refused; a new one gets both;
* status: ``done`` (the output exists), ``partial`` (only a started-marker does) or ``new``;
* the resume rules: without ``resume`` a requested stage that is done or partial is refused (nothing is
  redone or overwritten silently); with it a done stage is skipped (or, for a kind whose stages hand their
  results on in memory, re-entered: each resumes from its own files) and a partial one continues;
* the dependency checks: a requested stage whose input stage is neither requested nor done is refused,
  naming the input's output file and the ``--stages`` to run first;
* all refusals happen before the folder is touched, as one-line :class:`ConfigError` messages;
* each stage starts from the same threads and global RNG (``stage_threads()`` + ``torch.manual_seed``),
  so a stage's result does not depend on what ran before it in the process;
* the summary JSON, written atomically after each stage and at the end;
* under torchrun (:mod:`autonav.utils.distributed`) rank 0 alone claims the folder, checks it and writes
  the records and the summary, and hands its decisions (or its refusal) to the other ranks; every rank then
  runs every stage, whose training is data-parallel and whose files only rank 0 writes, and the ranks meet
  at a barrier after each stage.

``--stages`` text is parsed by :func:`parse_stage_names`. No import from the layers above ``utils``: what
differs between kinds (the config comparison, the JSON encoding of results) comes in as functions.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from autonav.config import to_dict
from autonav.errors import ConfigError, RunFolderError
from autonav.utils.files import atomic_write_bytes, atomic_write_json
from autonav.utils.json_data import json_plain
from autonav.utils.run_folder import claim_run_folder, is_empty

StageStatus = Literal["done", "partial", "new"]


@dataclass(frozen=True)
class Need:
    """An input of a stage: stage ``stage`` must be complete (or run first in the same call).

    The refusal reads ``"{input's output}: stage {name} {why}; run --stages {stage} first{hint}"``; ``why``
    defaults to ``"needs stage {stage}"``.
    """

    stage: str
    why: str = ""
    hint: str = ""


@dataclass(frozen=True)
class Stage:
    """One stage of a run kind, as data."""

    name: str
    run: Callable[[], Any]
    """Runs (or continues) the stage; returns its summary entry."""
    done: str
    """Path under the run folder whose existence means the stage is complete."""
    started: tuple[str, ...] = ()
    """Paths (or glob patterns) under the run folder any of which means the stage was started."""
    needs: tuple[Need, ...] = ()


@dataclass(frozen=True)
class RunKind:
    """What differs between kinds of staged runs (everything else is :class:`StagedRun`'s)."""

    name: str
    """The run kind of :data:`autonav.utils.run_folder.RUN_KINDS` (the folder's claim and kind record)."""
    noun: str
    """What the folder holds, in refusals: ``folder is not empty and holds no {noun}``."""
    owner: str
    """Who was started with the saved config, in refusals: ``"this retrain folder"``."""
    difference: Callable[[object, Any], tuple[str, Any, Any] | None]
    """``(saved config document, config) -> (key, saved value, value now)`` or None when they agree."""
    summary: str
    """The summary JSON's file name under the run folder."""
    stage_entries: bool = True
    """Each stage's result goes into the summary under its name (merged into the summary found there) and the
    summary is rewritten after each stage; False: the summary is the ``closing`` alone, written at the end."""
    reopen_needs_resume: bool = False
    """An existing run folder (one with ``config.yaml``) is refused without ``resume``, whatever its stages."""
    rewrite_config: bool = False
    """``config.yaml`` is rewritten on every call (a kind whose ``difference`` ignores part of the config)."""
    skip_done: bool = True
    """With ``resume`` a done stage is skipped; False: re-entered (its results are handed on in memory)."""
    isolate_stages: bool = True
    """Each stage under ``stage_threads()`` and ``torch.manual_seed(seed)``; False: seeded once, up front."""
    agent_key: str | None = None
    """A ``run.json`` entry naming the agent, refused first and with its own message (``--agent``)."""
    default_agent: str = ""
    """What a missing ``agent_key`` entry means in that message."""


@dataclass
class StagedResult:
    """What one call of :meth:`StagedRun.run` did."""

    ran: list[str]
    skipped: list[str]
    reached: str | None
    """The last declared stage whose output exists, or None."""
    summary: dict[str, Any]
    results: dict[str, Any] = field(default_factory=dict)
    """The entries of the stages run in this call."""
    new_folder: bool = False


def _read_record(path: Path, parse: Callable[[str], Any]) -> dict[str, Any]:
    """A run folder's own record (``config.yaml``, ``run.json``, the summary) as a mapping, or one line.

    Why: these files are written by the run, but a hand edit, a copy in another encoding or a torn disk made
    ``--resume`` end in a ``UnicodeDecodeError``/``JSONDecodeError`` traceback.
    """
    try:
        data = parse(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        problem = "not UTF-8 text"
    except (ValueError, yaml.YAMLError):  # json.JSONDecodeError is a ValueError
        problem = f"not valid {'YAML' if path.suffix in ('.yaml', '.yml') else 'JSON'}"
    except (OSError, RecursionError) as err:
        problem = f"unreadable ({type(err).__name__})"
    else:
        if isinstance(data, dict):
            return data
        problem = f"expected a mapping, got {type(data).__name__}"
    raise RunFolderError(f"{path}: {problem}; this run folder's record is damaged: restore the file or choose "
                         "another --out")


def parse_stage_names(text: str | None, known: Sequence[str], *, excluded: Mapping[str, str] | None = None,
                      owner: str = "") -> list[str]:
    """``"a,b"`` -> those stages in declaration order; None: every known stage not ``excluded``.

    ``excluded`` maps a stage this run does not have to the refusal given when it is named anyway;
    ``owner`` follows "unknown stage 'x'" in that refusal (``" for the topological agent"``).
    """
    excluded = dict(excluded or {})
    if text is None:
        return [s for s in known if s not in excluded]
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in known]
    if unknown or not names:
        raise ConfigError(f"--stages: unknown stage {unknown[0] if unknown else text!r}{owner} "
                          f"(known: {','.join(known)})")
    for name, message in excluded.items():
        if name in names:
            raise ConfigError(message)
    return [s for s in known if s in names]


class StagedRun:
    """One run folder of one kind and its declared stages (module docstring)."""

    def __init__(self, out: str | Path, kind: RunKind, config: Any, seed: int, stages: Iterable[Stage], *,
                 run_info: dict[str, Any] | None = None, encode: Callable[[Any], Any] = lambda obj: obj) -> None:
        self.out = Path(out)
        self.kind = kind
        self.config = config
        self.seed = seed
        self.stages: dict[str, Stage] = {}
        for stage in stages:
            if stage.name in self.stages:
                raise ValueError(f"stage {stage.name!r} declared twice")
            self.stages[stage.name] = stage
        for stage in self.stages.values():
            for need in stage.needs:
                if need.stage not in self.stages:
                    raise ValueError(f"stage {stage.name!r} needs an undeclared stage {need.stage!r}")
        self.run_info = run_info
        """``run.json``: the flags the folder was started with; None for a kind that keeps none."""
        self.encode = encode
        """Applied to the summary before it is written (e.g. NaN -> None)."""

    @property
    def names(self) -> list[str]:
        return list(self.stages)

    @property
    def summary_path(self) -> Path:
        return self.out / self.kind.summary

    # -- status ----------------------------------------------------------------------------------------
    def status(self, name: str) -> StageStatus:
        """``done``, ``partial`` (interrupted) or ``new``, from which files exist."""
        stage = self.stages[name]
        if (self.out / stage.done).is_file():
            return "done"
        return "partial" if any(self._exists(p) for p in stage.started) else "new"

    def statuses(self) -> dict[str, StageStatus]:
        return {name: self.status(name) for name in self.stages}

    def reached(self) -> str | None:
        """The last declared stage that is complete."""
        return next((s for s in reversed(self.names) if self.status(s) == "done"), None)

    def _exists(self, pattern: str) -> bool:
        if any(c in pattern for c in "*?["):
            return any(p.is_file() for p in self.out.glob(pattern))
        return (self.out / pattern).is_file()

    # -- checks ----------------------------------------------------------------------------------------
    def check_folder(self, resume: bool) -> bool:
        """Later calls on a folder must use the config and flags it was started with; True for a new folder."""
        kind, out = self.kind, self.out
        saved_cfg, saved_run = out / "config.yaml", out / "run.json"
        if saved_cfg.is_file():
            if kind.reopen_needs_resume and not resume:
                raise ConfigError(f"{out}: holds an earlier {kind.noun}; pass --resume to continue it or choose "
                                  "another --out")
            diff = kind.difference(_read_record(saved_cfg, yaml.safe_load), self.config)
            if diff is not None:
                key, before_value, now = diff
                raise ConfigError(f"{saved_cfg}: {kind.owner} was started with another config ({key}: "
                                  f"{before_value!r} there, {now!r} now); use another --out")
            if self.run_info is not None:
                self._check_run_info(saved_run)
            return False
        if not is_empty(out):  # the lock and kind record are the claim's own
            raise ConfigError(f"{out}: folder is not empty and holds no {kind.noun}; choose another --out")
        return True

    def _check_run_info(self, saved_run: Path) -> None:
        kind, run_info = self.kind, self.run_info or {}
        before = _read_record(saved_run, json.loads) if saved_run.is_file() else {}
        key = kind.agent_key
        if key is not None and before.get(key) != run_info.get(key):
            raise ConfigError(f"{saved_run}: this folder holds a {before.get(key) or kind.default_agent} agent's "
                              f"{kind.noun}, not a {run_info.get(key) or kind.default_agent} one (--{key}); "
                              "use another --out")
        for name, value in run_info.items():
            if before.get(name) != value:
                raise ConfigError(f"{saved_run}: {kind.owner} was started with {name}={before.get(name)!r}, "
                                  f"not {value!r}; use another --out")

    def check_stages(self, requested: Sequence[str], resume: bool,
                     statuses: Mapping[str, StageStatus] | None = None) -> None:
        """The resume rules, then every requested stage's inputs (one-line refusals)."""
        unknown = [s for s in requested if s not in self.stages]
        if unknown:
            raise ConfigError(f"--stages: unknown stage {unknown[0]!r} (known: {','.join(self.names)})")
        statuses = statuses if statuses is not None else self.statuses()
        for name in requested:
            if statuses[name] == "done" and not resume:
                raise ConfigError(f"{self.out}: stage {name} is already complete; pass --resume to skip it, "
                                  "or choose another --out")
            if statuses[name] == "partial" and not resume:
                raise ConfigError(f"{self.out}: stage {name} was interrupted; pass --resume to continue it")
        for name in requested:
            for need in self.stages[name].needs:
                if need.stage not in requested and statuses[need.stage] != "done":
                    why = need.why or f"needs stage {need.stage}"
                    raise ConfigError(f"{self.out / self.stages[need.stage].done}: stage {name} {why}; "
                                      f"run --stages {need.stage} first{need.hint}")

    # -- the run ---------------------------------------------------------------------------------------
    def run(self, requested: Sequence[str] | None = None, *, resume: bool = False,
            on_new: Callable[[], None] | None = None, header: Callable[[], Mapping[str, Any]] | None = None,
            closing: Callable[[StagedResult], Mapping[str, Any]] | None = None) -> StagedResult:
        """Check everything, then run the requested stages (all declared ones if None) in declaration order.

        ``on_new`` writes a new folder's own records after ``config.yaml`` / ``run.json``; ``header``
        gives the summary's leading entries (after the folder exists); ``closing`` its last ones.
        """
        unknown = [s for s in requested or () if s not in self.stages]
        if unknown:
            raise ConfigError(f"--stages: unknown stage {unknown[0]!r} (known: {','.join(self.names)})")
        order = self.names if requested is None else [s for s in self.names if s in requested]
        from autonav.utils import distributed

        with claim_run_folder(self.out, self.kind.name):
            # Decide everything before touching the folder, so a refused call leaves it as it was.
            def decide() -> tuple[bool, dict[str, StageStatus]]:
                new_folder = self.check_folder(resume)
                statuses = self.statuses()
                self.check_stages(order, resume, statuses)
                if new_folder or self.kind.rewrite_config:
                    self._write_records(new_folder)
                if new_folder and on_new is not None:
                    on_new()
                return new_folder, statuses

            new_folder, statuses = distributed.on_main(decide)  # rank 0 decides, every rank follows
            main = distributed.is_main()
            summary: dict[str, Any] = {}
            if self.kind.stage_entries and self.summary_path.is_file():
                summary = _read_record(self.summary_path, json.loads)
            if header is not None:
                summary.update(header())
            result = StagedResult(ran=[], skipped=[], reached=None, summary=summary, new_folder=new_folder)
            if not self.kind.isolate_stages:
                import torch

                torch.manual_seed(self.seed)
            for name in order:
                if statuses[name] == "done" and self.kind.skip_done:
                    result.skipped.append(name)
                    continue
                result.results[name] = self._run_stage(self.stages[name])
                distributed.barrier()  # every rank sees the stage's files before the next one starts
                result.ran.append(name)
                if self.kind.stage_entries:
                    summary[name] = result.results[name]
                    if main:
                        atomic_write_json(self.summary_path, self.encode(summary))
            result.reached = self.reached()
            if self.kind.stage_entries:
                summary["stage_reached"] = result.reached
            if closing is not None:
                summary.update(closing(result))
            if main:
                atomic_write_json(self.summary_path, self.encode(summary))
            distributed.barrier()
            return result

    def _run_stage(self, stage: Stage) -> Any:
        if not self.kind.isolate_stages:
            return stage.run()
        import torch

        from autonav.utils.threads import stage_threads

        with stage_threads():  # each stage as if run alone: same threads and global RNG (item 7)
            torch.manual_seed(self.seed)
            return stage.run()

    def _write_records(self, new_folder: bool) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.out / "config.yaml",
                           yaml.safe_dump(json_plain(to_dict(self.config)), sort_keys=False).encode())
        if new_folder and self.run_info is not None:
            atomic_write_json(self.out / "run.json", self.run_info)


__all__ = ["Need", "RunKind", "Stage", "StageStatus", "StagedResult", "StagedRun", "parse_stage_names"]
