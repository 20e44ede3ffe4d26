"""The ``autonav`` console script: discovers sub-commands in :mod:`autonav.commands`.

User mistakes surface as :class:`~autonav.errors.AutonavError`; they are printed as one line on stderr
with exit status 2, never as a traceback.

``autonav --threads N COMMAND`` overrides the thread policy of :mod:`autonav.utils.threads` for the
whole run (this process's intra-op threads; workers keep 1).

Under ``torchrun --nproc-per-node K autonav ...`` every rank joins the process group before its command
runs (:func:`autonav.utils.distributed.init_distributed`; a plain process stays a world of one), and only
rank 0 prints a refusal: every rank raises it, so all exit with status 2.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import pkgutil
import sys
import typing
from collections.abc import Sequence

import autonav.commands
from autonav import __version__
from autonav.errors import AutonavError
from autonav.utils import threads


MAX_THREADS_PER_CORE = 4
"""``--threads`` admits up to this many threads per available core. Why a bound: OpenMP allocates a stack
per thread up front, so ``--threads 100000`` ended in ``libgomp: Out of memory``, and more threads than a
few per core only slow the run."""


def _thread_count(text: str) -> int:
    """``--threads``: an integer in ``[1, MAX_THREADS_PER_CORE * cores]``."""
    value = int(text) if text.isdigit() and len(text) < 10 else 0
    cores = threads.available_cores()
    if not 1 <= value <= MAX_THREADS_PER_CORE * cores:
        raise argparse.ArgumentTypeError(f"expected an integer in [1, {MAX_THREADS_PER_CORE * cores}] "
                                         f"({MAX_THREADS_PER_CORE} per core, {cores} cores here), got {text!r}")
    return value


class _OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose refusals are one line, like every other autonav refusal (exit status 2).

    Why: argparse prints the whole usage block before its error, so a bad ``--seed`` read as a wall of text.
    """

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """Parser with one sub-parser per module in :mod:`autonav.commands`."""
    parser = _OneLineParser(prog="autonav", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"autonav {__version__}")
    parser.add_argument("--threads", type=_thread_count, default=None, metavar="N",
                        help="torch intra-op threads of this process (default: cores / processes the run starts)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for info in sorted(pkgutil.iter_modules(autonav.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"autonav.commands.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the process exit status."""
    threads.set_process_env()  # before the commands import torch, so this process's OpenMP sees it too
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.threads is not None:
        threads.set_threads_override(args.threads)
        threads.configure_threads(threads=args.threads)  # commands that never call the policy get it too
    main_rank = True
    try:
        main_rank = _join_ranks()
        return int(args.func(args) or 0)
    except AutonavError as err:
        if main_rank:
            print(f"autonav {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        message = _unwritable(err)
        if message is None:
            raise
        if main_rank:
            print(f"autonav {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if main_rank:
            print(f"autonav {args.command}: interrupted (resume with --resume)", file=sys.stderr)
        return 130
    finally:
        _leave_ranks()


def _unwritable(err: OSError) -> str | None:
    """One line for a write that failed for want of room or permission (a safety net behind the commands'
    own checks of their outputs, :mod:`autonav.utils.outputs`); None for any other ``OSError`` (a bug)."""
    from autonav.utils.outputs import disk_full, is_disk_full

    where = err.filename if err.filename is not None else "an output file"
    if is_disk_full(err):
        return str(disk_full(where))
    if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"cannot write {where}: {err.strerror}; choose another --out"
    return None


def _join_ranks() -> bool:
    """Join torchrun's process group when this process is one of its ranks; True on rank 0 (or alone)."""
    import os

    world = os.environ.get("WORLD_SIZE", "1")
    if not world.isdigit() or int(world) <= 1:  # no torchrun: no torch.distributed import either
        return True
    from autonav.utils.distributed import init_distributed

    return init_distributed().main


def _leave_ranks() -> None:
    if "torch.distributed" in sys.modules:
        from autonav.utils.distributed import destroy

        destroy()


if __name__ == "__main__":
    sys.exit(main())
