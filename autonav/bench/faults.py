"""Killing a Ray worker mid-trial, to show that a trial resumes from its folder: what runs in the workers
(each attempt records its PID) and the watcher that SIGKILLs one.

``benchmarks/tools/ray_fault.py`` drives it on a tiny compare; ``tests/test_trials_search.py`` on a stand-in
trial. The PID files live outside the trial's folder, which a run must find empty or holding its own files.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autonav.utils.trials import Trial


# -- what runs in the workers ---------------------------------------------------------------------------

def pid_file(attempts: Path, name: str) -> Path:
    """Where the attempts of trial ``name`` (``baseline/seed0``) record their PIDs."""
    return attempts / f"{name.replace('/', '-')}.pids"


def recorded(attempts: Path, fn: Callable[[Trial], Any], trial: Trial) -> Any:
    """``fn(trial)``, after appending this process's PID to the trial's PID file: one line per attempt.

    The file lives outside the trial's folder, which a run must find empty or holding its own files."""
    attempts.mkdir(parents=True, exist_ok=True)
    with pid_file(attempts, trial.name).open("a") as f:
        f.write(f"{os.getpid()}\n")
    return fn(trial)


def attempt_pids(path: Path) -> list[int]:
    """The PIDs of a trial's attempts so far (empty before its first)."""
    return [int(line) for line in path.read_text().split()] if path.is_file() else []


# -- the watcher ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Target:
    """A trial the watcher may kill: its name, folder, and PID file."""

    name: str
    folder: Path
    pids: Path


@dataclass
class Kill:
    """What the watcher did: the trial, the worker PID, and the ``kept`` files present then (mtime_ns)."""

    trial: str
    pid: int
    trigger: str
    after_s: float
    kept: dict[str, int] = field(default_factory=dict)

    def untouched(self, folder: Path) -> list[str]:
        """The kept files that are still as they were at the kill (raises if one was rewritten or removed)."""
        changed = [name for name, mtime in self.kept.items()
                   if not (folder / name).is_file() or (folder / name).stat().st_mtime_ns != mtime]
        if changed:
            raise AssertionError(f"{self.trial}: {', '.join(changed)} rewritten after the kill (the stage was redone)")
        return sorted(self.kept)


class Killer(threading.Thread):
    """SIGKILLs the worker of the first target whose ``trigger`` file exists while its first attempt runs
    (its ``finished`` file absent), once; :attr:`kill` says what it did."""

    def __init__(self, targets: Sequence[Target], trigger: str, finished: str, kept: Sequence[str] = (),
                 poll_s: float = 0.02) -> None:
        super().__init__(daemon=True)
        self.targets, self.trigger, self.finished = list(targets), trigger, finished
        self.kept, self.poll_s = kept, poll_s
        self.kill: Kill | None = None
        self.started_at = time.perf_counter()
        self._halt = threading.Event()

    def stop(self) -> Kill | None:
        self._halt.set()
        self.join()
        return self.kill

    def run(self) -> None:
        while not self._halt.is_set() and self.kill is None:
            for target in self.targets:
                if self._ready(target):
                    self._kill(target)
                    break
            self._halt.wait(self.poll_s)

    def _ready(self, target: Target) -> bool:
        return ((target.folder / self.trigger).is_file() and not (target.folder / self.finished).exists()
                and len(attempt_pids(target.pids)) == 1)

    def _kill(self, target: Target) -> None:
        pid = attempt_pids(target.pids)[0]
        if pid == os.getpid():
            raise RuntimeError(f"{target.name} runs in this process, not in a Ray worker")
        kept = {str(p.relative_to(target.folder)): p.stat().st_mtime_ns
                for pattern in self.kept for p in target.folder.glob(pattern) if p.is_file()}
        os.kill(pid, signal.SIGKILL)
        self.kill = Kill(target.name, pid, self.trigger, time.perf_counter() - self.started_at, kept)


def retries(attempts: Path) -> dict[str, int]:
    """Attempts per trial, from the PID files (a count above 1 is a retry)."""
    return {p.stem: len(attempt_pids(p)) for p in sorted(attempts.glob("*.pids"))}


__all__ = ["Kill", "Killer", "Target", "attempt_pids", "pid_file", "recorded", "retries"]
