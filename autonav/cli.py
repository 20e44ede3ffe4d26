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
import importlib
import pkgutil
import sys
from collections.abc import Sequence

import autonav.commands
from autonav import __version__
from autonav.errors import AutonavError
from autonav.utils import threads


def _positive_int(text: str) -> int:
    value = int(text) if text.isdigit() else 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """Parser with one sub-parser per module in :mod:`autonav.commands`."""
    parser = argparse.ArgumentParser(prog="autonav", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"autonav {__version__}")
    parser.add_argument("--threads", type=_positive_int, default=None, metavar="N",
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
    except KeyboardInterrupt:
        if main_rank:
            print(f"autonav {args.command}: interrupted (resume with --resume)", file=sys.stderr)
        return 130
    finally:
        _leave_ranks()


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
