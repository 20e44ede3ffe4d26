"""Atomic checkpoint files.

A checkpoint is written to a temporary file in the same folder and moved into place with
:func:`os.replace` (as every output is, see :mod:`autonav.utils.files`), so a job killed at any instant
(even by SIGKILL) leaves either the old or the new checkpoint, never a torn one. Loading uses
``weights_only=True``: a checkpoint holds tensors and plain data only, and loading never executes code.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from autonav.errors import CheckpointError
from autonav.utils.files import atomic_write_bytes, atomic_write_json
from autonav.utils.outputs import disk_full, is_disk_full

__all__ = ["TORN_HINT", "atomic_write_bytes", "atomic_write_json", "load_checkpoint", "save_checkpoint"]


TORN_HINT = "delete that file and run again with --resume, which redoes what it held"
"""The fix a torn checkpoint or shard message ends with: a run folder's files are all recomputable."""


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """``torch.save`` ``state`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(state, tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; checkpoints are meant to be shared like other outputs
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if is_disk_full(err):  # torch's own writer says only "unexpected pos" on a full disk
            raise disk_full(path) from None
        raise


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint` (``weights_only=True``)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # corrupt or foreign file: one line, no traceback
        raise CheckpointError(f"{path}: not a readable autonav checkpoint ({type(err).__name__}; torn by a crash "
                              f"or not a checkpoint): {TORN_HINT}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a dict checkpoint, got {type(state).__name__}")
    return state
