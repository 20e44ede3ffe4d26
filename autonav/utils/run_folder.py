"""Run folders: one run at a time per folder, and a record of what kind of run a folder holds.

Two ``autonav search --resume`` (or ``retrain --resume``) on one ``--out`` would duplicate the work and race
on every file, and ``--resume`` into a folder of another kind would write a search over a retrain. So the
commands claim their folder before they start::

    with claim_run_folder(out, "search"):
        run_search(config, out, resume=True)

The lock is ``fcntl.flock`` on ``OUT/.lock``, which holds the owner's PID for the refusal message. The
kernel drops a flock when its process dies, however it dies, so a killed run never blocks the next one and
there is no stale-lock clean-up to get wrong. The kind is ``OUT/run_kind.json``; folders written before it
existed are recognised from the files their run writes (:func:`folder_kind`).

No torch import here: the commands call this before they load the heavy modules, so a refusal is instant.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from autonav import __version__
from autonav.errors import RunFolderError
from autonav.utils.files import atomic_write_json

LOCK_NAME = ".lock"
KIND_NAME = "run_kind.json"
BOOKKEEPING: frozenset[str] = frozenset({LOCK_NAME, KIND_NAME})
"""Files the claim itself writes; a folder holding only these is still empty for a new run."""
RUN_KINDS: tuple[str, ...] = ("search", "retrain", "retrain-topological")

_HELD: dict[str, str] = {}
"""The folders this process holds (real path -> kind): a claim inside a claim of the same folder re-enters it
(a command claims its folder before the heavy imports, then the staged run it calls claims it again)."""


def is_empty(out: str | Path) -> bool:
    """True when ``out`` is missing or holds nothing but the claim's own files (a new run may start there)."""
    out = Path(out)
    if not out.is_dir():
        return not out.exists()
    return all(entry.name in BOOKKEEPING for entry in out.iterdir())


def folder_kind(out: str | Path) -> str | None:
    """The kind of run ``out`` holds (one of :data:`RUN_KINDS`), or None if it holds none."""
    out = Path(out)
    record = out / KIND_NAME
    if record.is_file():
        return _read_kind(record)
    return _kind_from_files(out)


def check_kind(out: str | Path, kind: str) -> None:
    """Refuse a folder that holds another kind of run, or files that are no run at all."""
    if kind not in RUN_KINDS:
        raise ValueError(f"unknown run kind {kind!r} (known: {', '.join(RUN_KINDS)})")
    if is_empty(out):
        return
    found = folder_kind(out)
    if found is None:
        raise RunFolderError(f"{out}: folder is not empty and holds no autonav run; choose another --out")
    if found != kind:
        raise RunFolderError(f"{out}: holds a {found} run, not a {kind} run; choose another --out")


def record_kind(out: str | Path, kind: str) -> None:
    """Write ``out/run_kind.json`` unless the folder already has one (a run never changes kind)."""
    if kind not in RUN_KINDS:
        raise ValueError(f"unknown run kind {kind!r} (known: {', '.join(RUN_KINDS)})")
    record = Path(out) / KIND_NAME
    if not record.is_file():
        atomic_write_json(record, {"kind": kind, "autonav_version": __version__})


@contextmanager
def claim_run_folder(out: str | Path, kind: str) -> Iterator[Path]:
    """Hold ``out`` exclusively for the body, after checking that it is empty or holds a ``kind`` run.

    A refused or failed start that wrote nothing leaves the folder as it was (no lock file, no record).
    Within the process holding ``out`` a second claim of the same kind re-enters it (and does nothing).
    Under torchrun rank 0 alone takes the lock and the other ranks share its claim: they enter the body
    once rank 0 holds the folder, or raise the refusal rank 0 got.
    """
    out = Path(out)
    key = os.path.realpath(out)
    held = _HELD.get(key)
    if held is not None:
        if held != kind:
            raise RunFolderError(f"{out}: this process holds it for a {held} run, not a {kind} run")
        yield out
        return
    ranks = _ranks()
    if ranks is not None and not ranks.context().main:
        ranks.on_main(lambda: None)  # rank 0's claim below; its refusal is raised here too
        _HELD[key] = kind
        try:
            yield out
        finally:
            _HELD.pop(key, None)
        return
    claim: list[tuple[int, set[str], bool]] = []
    if ranks is not None:
        ranks.on_main(lambda: claim.append(_acquire(out, kind)))
    else:
        claim.append(_acquire(out, kind))
    fd, had, created = claim[0]
    _HELD[key] = kind
    try:
        yield out
    finally:
        _HELD.pop(key, None)
        if is_empty(out):  # the run stopped before writing anything: undo the claim's own files
            _forget(out, BOOKKEEPING - had, created=created)
        os.close(fd)


def _acquire(out: Path, kind: str) -> tuple[int, set[str], bool]:
    """Lock ``out`` and check and record its kind: (lock fd, bookkeeping files there before, folder created)."""
    created = not out.exists()
    if not created and not out.is_dir():
        raise RunFolderError(f"{out}: exists and is not a folder; choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunFolderError(f"{out}: cannot create the folder ({err.strerror}); choose another --out") from None
    had = {name for name in BOOKKEEPING if (out / name).exists()}
    fd = _lock(out)
    try:
        check_kind(out, kind)
    except RunFolderError:
        _forget(out, BOOKKEEPING - had, created=False)
        if is_empty(out):
            _forget(out, BOOKKEEPING - had, created=created)
        os.close(fd)
        raise
    record_kind(out, kind)
    return fd, had, created


def _ranks():  # noqa: ANN202 (a module, or None)
    """:mod:`autonav.utils.distributed` when this process is one of several torchrun ranks, else None (and no
    torch import: a single process's refusals stay instant)."""
    if not os.environ.get("WORLD_SIZE", "1").isdigit() or int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return None
    from autonav.utils import distributed

    return distributed if distributed.context().distributed else None


def _read_kind(record: Path) -> str:
    try:
        kind = json.loads(record.read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        kind = None
    if kind not in RUN_KINDS:
        raise RunFolderError(f"{record}: not a run-kind record (expected {{\"kind\": one of {list(RUN_KINDS)}}})")
    return str(kind)


def _kind_from_files(out: Path) -> str | None:
    """Folders from before ``run_kind.json``: a retrain has config.yaml + run.json, a search config.yaml and
    its first stage's files, or a finished search architecture.json + search_summary.json."""
    if (out / "config.yaml").is_file() and (out / "run.json").is_file():
        try:
            agent = json.loads((out / "run.json").read_text()).get("agent")
        except (OSError, ValueError, AttributeError):
            raise RunFolderError(f"{out / 'run.json'}: unreadable run record; choose another --out") from None
        return "retrain-topological" if agent == "topological" else "retrain"
    if (out / "config.yaml").is_file() and ((out / "stage1").is_dir() or (out / "data" / "frames_train").is_dir()):
        return "search"
    if (out / "architecture.json").is_file() and (out / "search_summary.json").is_file():
        return "search"
    return None


def _lock(out: Path) -> int:
    """An fd holding the flock on ``out/.lock``; refuses at once (no waiting) when another process holds it.

    After locking, the path must still name the locked file: a run that gave its claim back unlinks the
    file, and a lock on the orphaned inode would exclude nobody.
    """
    path = out / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            raise RunFolderError(f"{out}: in use by another autonav run (PID {holder}); wait for it to finish "
                                 "or choose another --out") from None
        if _same_file(fd, path):
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return fd
        os.close(fd)


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.fstat(fd).st_ino == os.stat(path).st_ino
    except FileNotFoundError:
        return False


def _read_pid(fd: int) -> str:
    text = os.pread(fd, 32, 0).decode(errors="replace").strip()
    return text if text.isdigit() else "unknown"


def _forget(out: Path, names: frozenset[str] | set[str], created: bool) -> None:
    for name in names:
        try:
            (out / name).unlink()
        except FileNotFoundError:
            pass
    if created:
        try:
            out.rmdir()
        except OSError:
            pass


__all__ = ["BOOKKEEPING", "KIND_NAME", "LOCK_NAME", "RUN_KINDS", "check_kind", "claim_run_folder", "folder_kind",
           "is_empty", "record_kind"]
