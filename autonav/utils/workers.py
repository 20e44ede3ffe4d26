"""Worker processes that leave Ctrl-C to their parent.

A terminal's Ctrl-C sends SIGINT to the whole process group, so every pool worker raised its own
``KeyboardInterrupt`` and printed a ``Process SpawnPoolWorker-N:`` traceback over the parent's one-line
"interrupted (resume with --resume)". Passing :func:`ignore_sigint` as the pool's ``initializer`` makes the
workers ignore it; the parent is interrupted, and leaving the ``with Pool(...)`` block terminates them.
"""

from __future__ import annotations

import signal


def ignore_sigint() -> None:
    """Pool initializer: this process ignores SIGINT (its parent handles Ctrl-C and then stops it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


__all__ = ["ignore_sigint"]
