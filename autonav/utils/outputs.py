"""Checks of an output path, made before any work, and the one message for a full disk.

Why before: a read-only ``--out`` used to fail with a ``PermissionError`` traceback only after the work
(``eval`` scored every episode first), and an ``--out`` naming a device, a FIFO or a symlink was replaced by
a regular file (``export --baseline --out /dev/null`` run as root). Each command checks its outputs here
first and gets one line naming the flag and the path. No torch import: the checks stay instant.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from autonav.errors import OutputError

DISK_FULL_ERRNOS: frozenset[int] = frozenset({errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)})
"""``OSError`` numbers that mean "no room": a full disk, a file-size limit (``ulimit -f``), a quota."""


def check_output_file(path: str | Path, flag: str = "--out") -> Path:
    """Refuse an output file path that cannot be written, or must not be replaced; returns it as a Path.

    Admitted: a new path whose nearest existing parent is a writable folder, or an existing regular file
    (not a symlink) in a writable folder. Refused: a folder, a device, a FIFO, a socket, a symlink (an
    atomic write would replace the link, not write through it), a path under a file, a read-only folder.
    """
    path = Path(path)
    if path.is_symlink():
        raise OutputError(f"{flag} {path}: is a symbolic link; name the file itself (it would be replaced)")
    if path.exists():
        mode = os.stat(path).st_mode
        if stat.S_ISDIR(mode):
            raise OutputError(f"{flag} {path}: is a folder; expected a file name")
        if not stat.S_ISREG(mode):
            raise OutputError(f"{flag} {path}: is not a regular file (a device, FIFO or socket); "
                              "choose a file name")
    _check_folder_writable(path.parent, flag, path)
    return path


def check_output_folder(path: str | Path, flag: str = "--out") -> Path:
    """Refuse an output folder that is a file, lies under a file, or cannot be written; returns it as a Path."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{flag} {path}: exists and is not a folder; choose another {flag}")
    _check_folder_writable(path, flag, path)
    return path


def _check_folder_writable(folder: Path, flag: str, named: Path) -> None:
    """The nearest existing ancestor of ``folder`` (itself included) must be a folder this process may write."""
    probe = folder if str(folder) else Path(".")
    while not probe.exists():
        if probe.is_symlink():  # a dangling link
            raise OutputError(f"{flag} {named}: {probe} is a broken symbolic link")
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if not probe.is_dir():
        raise OutputError(f"{flag} {named}: {probe} is a file, so nothing can be written under it")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {named}: folder {probe} is not writable; choose another {flag}")


def is_disk_full(err: BaseException) -> bool:
    """True for an ``OSError`` meaning no room, and for torch's writer failing on one ("unexpected pos")."""
    if isinstance(err, OSError):
        return err.errno in DISK_FULL_ERRNOS
    text = str(err)
    return isinstance(err, RuntimeError) and ("unexpected pos" in text or "file write failed" in text
                                             or "failed writing" in text)


def disk_full(path: str | Path) -> OutputError:
    """The one-line error for a write that ran out of room."""
    return OutputError(f"disk full while writing {path} (free some space, then run again; --resume "
                       "continues a run)")


__all__ = ["DISK_FULL_ERRNOS", "check_output_file", "check_output_folder", "disk_full", "is_disk_full"]
