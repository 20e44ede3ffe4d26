"""The ``autonav`` console script: discovers sub-commands in :mod:`autonav.commands`.

User mistakes surface as :class:`~autonav.errors.AutonavError`; they are printed as one line on stderr
with exit status 2, never as a traceback.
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


def build_parser() -> argparse.ArgumentParser:
    """Parser with one sub-parser per module in :mod:`autonav.commands`."""
    parser = argparse.ArgumentParser(prog="autonav", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"autonav {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for info in sorted(pkgutil.iter_modules(autonav.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"autonav.commands.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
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
