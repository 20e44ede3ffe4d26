"""``autonav-torchrun``: ``torchrun`` for autonav commands, ending with autonav's own one-line errors.

    autonav-torchrun --nproc-per-node 2 retrain --arch A.json --config searches/quick.yaml --out runs/r
    # the same as: torchrun --nproc-per-node 2 -m autonav.cli retrain ...

Everything before the autonav command goes to torchrun (``--nnodes``, ``--rdzv-endpoint``, ...). Plain
``torchrun`` runs the same processes; what differs is the end of a refused run: a rank that exits with
autonav's status 2 makes torchrun raise its ``ChildFailedError`` report, a launcher traceback printed
after rank 0's one-line message. Here that report is dropped and the rank's exit status returned.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence

def command_names() -> frozenset[str]:
    """The autonav sub-commands: the modules of :mod:`autonav.commands`, as ``autonav.cli`` discovers them."""
    import pkgutil

    import autonav.commands

    return frozenset(info.name for info in pkgutil.iter_modules(autonav.commands.__path__))


def split_command(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(torchrun's options, the autonav command and its arguments), split at the first command name."""
    commands = command_names()
    for i, token in enumerate(argv):
        if token in commands and (i == 0 or not argv[i - 1].startswith("--") or "=" in argv[i - 1]
                                  or argv[i - 1] in ("--standalone", "--no-python", "--run-path")):
            return list(argv[:i]), list(argv[i:])
    raise SystemExit(f"autonav-torchrun: error: no autonav command (one of {', '.join(sorted(commands))}) in the "
                     "arguments")


class _RefusalNoise(logging.Filter):
    """Drops the launcher's log lines about ranks it stops after autonav's refusal (exit status 2): the
    SIGTERM it sends the other ranks and the "failed (exitcode: 2)" line. Other failures are still logged."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return "exitcode: 2)" not in message and "closing signal SIGTERM" not in message


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command on torchrun's ranks; returns the first failed rank's exit status (0 when all pass)."""
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.run import parse_args, run

    launcher, command = split_command(sys.argv[1:] if argv is None else argv)
    logging.getLogger("torch.distributed.elastic.multiprocessing.api").addFilter(_RefusalNoise())
    try:
        run(parse_args([*launcher, "-m", "autonav.cli", *command]))
    except ChildFailedError as err:
        _, failure = err.get_first_failure()
        return failure.exitcode if failure.exitcode > 0 else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
