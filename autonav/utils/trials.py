"""Independent trials, run one after another in this process or as tasks on Ray (issue 14, part 2).

A *trial* is one job with its own output folder (``benchmarks/evidence/compare.py``: one agent retrained and
evaluated at one seed). :func:`run_trials` calls ``fn(trial)`` for each:

* ``ray_address=None``: sequentially, in this process, in order (what every run did before Ray);
* ``ray_address="local"``: each trial is a task on a Ray started here, sized to this machine
  (``num_cpus`` = its cores), shut down when the trials are done;
* any other address (``host:port``, ``auto``, ``ray://host:10001``): the same tasks on that cluster. The
  trial folders must then be on a filesystem every node sees, and autonav installed on every node.

Ray runs the same ``fn`` as the sequential path, so a trial's outcome is the same either way. A trial whose
worker process dies (killed, out of memory, its node lost) is run again, up to ``max_retries`` times, in
the same folder: ``fn`` must resume from what the folder holds (every autonav stage does, with
``resume=True``). An exception raised *by* a trial is not retried (a bad config fails the same way twice);
it propagates as raised, after the other trials have finished, so their work is kept for a rerun.

On Ray, ``fn`` may live in the script being run (Ray ships ``__main__`` by value, and puts the script's
folder on the workers' ``sys.path``, so its sibling scripts import by name); a script or test module
imported any other way is shipped with :func:`ship_by_value`. Whatever a trial hands to worker processes
of its own (a ``multiprocessing`` pool's jobs) must be importable from a module: in a Ray worker
``__main__`` is Ray's, not the script.

Ray is an optional extra (``pip install autonav[ray]``) and imported only when asked for. A missing Ray
or an unreachable address is a :class:`TrialError` with a one-line message.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

from autonav.errors import AutonavError

R = TypeVar("R")

LOCAL = "local"
"""``ray_address`` value that starts a Ray on this machine (Ray's own name for it)."""

CONNECT_TIMEOUT_S = 5.0
"""How long a given address may take to accept a connection before the run stops with an error."""

INSTALL_HINT = "pip install autonav[ray]"


class TrialError(AutonavError):
    """Trials could not be run: Ray missing or unreachable, or a trial's worker kept dying."""


@dataclass(frozen=True)
class Trial:
    """One independent job: ``name`` for messages, ``out`` its own folder, ``args`` what ``fn`` needs
    besides (anything picklable)."""

    name: str
    out: Path
    args: Any = None


def available_cpus() -> int:
    """Cores this process may run on (the affinity mask where the platform has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS
        return os.cpu_count() or 1


def import_ray() -> Any:
    """The ``ray`` module, or a one-line :class:`TrialError` naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise TrialError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def add_ray_arguments(parser: Any, what: str) -> None:
    """``--ray [ADDRESS]``, ``--max-retries`` and ``--trial-cpus`` on an ``argparse`` parser whose trials are
    ``what`` (``"the seeds"``), the same three flags in every multi-trial script."""
    parser.add_argument("--ray", nargs="?", const=LOCAL, default=None, metavar="ADDRESS",
                        help=f"run {what} as trials on Ray: a local one sized to this machine, or the cluster at "
                             "ADDRESS (needs pip install autonav[ray])")
    parser.add_argument("--max-retries", type=int, default=2, help="with --ray: reruns of a trial whose worker dies")
    parser.add_argument("--trial-cpus", type=float, default=1, help="with --ray: CPUs each trial reserves")


def ship_by_value(*modules: ModuleType) -> None:
    """Have Ray send the functions and classes of ``modules`` by value, not by name.

    A trial function from a script (``benchmarks/*.py`` imported by another script or a test) or a test
    module cannot be imported in a Ray worker, whose ``sys.path`` and ``__main__`` are Ray's; ``__main__``
    itself is always sent by value. Call before :func:`run_trials` (needs Ray). A module that imports torch
    and reads an attribute named like a torch submodule (``arch.ops``: ``torch.ops``) cannot be sent this
    way (cloudpickle tries to send that submodule too); leave such a module to be imported by name.
    """
    ray = import_ray()
    for module in modules:
        if module.__name__ != "__main__":
            ray.cloudpickle.register_pickle_by_value(module)


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a ``[ray://]host:port`` address; None for names Ray resolves itself (``auto``)."""
    rest = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """A one-line :class:`TrialError` unless ``address`` accepts a TCP connection within ``timeout`` s."""
    target = _host_port(address)
    if target is None:
        return
    try:
        with socket.create_connection(target, timeout=timeout):
            pass
    except OSError as err:
        raise TrialError(f"--ray {address}: cannot reach a Ray cluster there within {timeout:g} s "
                         f"({err.strerror or type(err).__name__})") from None


def _run_one(fn: Callable[[Trial], R], trial: Trial) -> R:
    trial.out.mkdir(parents=True, exist_ok=True)
    return fn(trial)


def run_trials(trials: Sequence[Trial], fn: Callable[[Trial], R], ray_address: str | None = None,
               max_retries: int = 2, *, cpus_per_trial: float = 1) -> list[R]:
    """``[fn(t) for t in trials]``, sequentially (``ray_address=None``) or as Ray tasks (module docstring).

    ``cpus_per_trial`` is what each task reserves on Ray (so at most ``cores / cpus_per_trial`` run at
    once). The Ray comes from :func:`ray_session`: one already initialised in this process (an enclosing
    ``ray_session``, a test's ``ray.init``) is used as it is and left running.
    """
    trials = list(trials)
    names = [t.name for t in trials]
    if len(set(names)) != len(names) or len({t.out for t in trials}) != len(trials):
        raise ValueError("run_trials: every trial needs its own name and output folder")
    if ray_address is None:
        return [_run_one(fn, t) for t in trials]
    with ray_session(ray_address) as ray:
        return _run_on_ray(ray, trials, fn, max_retries, cpus_per_trial)


def check_ray(ray_address: str | None) -> None:
    """Before any work: a one-line :class:`TrialError` when ``--ray`` is asked for and Ray is missing or the
    address does not answer; nothing without ``--ray`` (None)."""
    if ray_address is None:
        return
    import_ray()
    if ray_address != LOCAL:
        check_reachable(ray_address)


@contextmanager
def ray_session(ray_address: str | None, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray connected for the block (``ray`` module yielded; None and nothing done when ``ray_address`` is None).

    Starts a local Ray sized to ``num_cpus`` (default: this machine's cores) for ``"local"``, joins the
    cluster at any other address, and shuts down on leaving what it started; a Ray already initialised in
    this process is used as it is and left running (so nested sessions share one).
    """
    if ray_address is None:
        yield None
        return
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    if ray_address == LOCAL:
        ray.init(address=LOCAL, num_cpus=num_cpus or available_cpus(), include_dashboard=False)
    else:
        check_reachable(ray_address)
        os.environ.setdefault("RAY_NUM_REDIS_GET_RETRIES", str(int(CONNECT_TIMEOUT_S)))
        try:
            ray.init(address=ray_address)
        except (ConnectionError, RuntimeError) as err:
            first = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise TrialError(f"--ray {ray_address}: cannot join the Ray cluster there ({first})") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _run_on_ray(ray: Any, trials: list[Trial], fn: Callable[[Trial], R], max_retries: int,
                cpus_per_trial: float) -> list[R]:
    task = ray.remote(_run_one)
    refs = [task.options(name=t.name, num_cpus=cpus_per_trial, max_retries=max_retries,
                         retry_exceptions=False).remote(fn, t) for t in trials]
    results: list[Any] = [None] * len(trials)
    failure: BaseException | None = None
    for i, (trial, ref) in enumerate(zip(trials, refs)):  # every trial runs to its end, then the first failure
        try:
            results[i] = ray.get(ref)
        except ray.exceptions.RayTaskError as err:  # raised by fn: the trial's own exception
            cause = getattr(err, "cause", None)
            if not isinstance(cause, AutonavError):  # a bug, not a user error: say where it happened
                print(f"trial {trial.name} failed in its Ray worker:\n{getattr(err, 'traceback_str', err)}",
                      file=sys.stderr)
            failure = failure or (cause if isinstance(cause, BaseException) else err)
        except ray.exceptions.RayError as err:  # worker or node died on every try
            failure = failure or TrialError(
                f"trial {trial.name}: its Ray worker died {max_retries + 1} time(s) "
                f"({type(err).__name__}); rerun to resume it from {trial.out}")
    if failure is not None:
        raise failure
    return results


__all__ = ["CONNECT_TIMEOUT_S", "LOCAL", "Trial", "TrialError", "add_ray_arguments", "available_cpus",
           "check_ray", "check_reachable", "import_ray", "ray_session", "run_trials", "ship_by_value"]
