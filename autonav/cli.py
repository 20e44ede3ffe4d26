"""The ``autonav`` console script: discovers sub-commands in :mod:`autonav.commands`.

User mistakes surface as :class:`~autonav.errors.AutonavError`; they are printed as one line on stderr
with exit status 2, never as a traceback.

``autonav --threads N COMMAND`` overrides the thread policy of :mod:`autonav.utils.threads` for the
whole run (this process's intra-op threads; workers keep 1).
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
    try:
        return int(args.func(args) or 0)
    except AutonavError as err:
        print(f"autonav {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"autonav {args.command}: interrupted (resume with --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
