"""The shared tail of every ``benchmarks/`` script: one-line errors, and the report files it leaves.

A benchmark is a command a reader reruns to check a number quoted in an issue note, so each one ends alike:
a user mistake (an :class:`~autonav.errors.AutonavError`: a bad config, a missing run folder, no Ray) is one
line ``<script>: error: ...`` on stderr with exit status 2, as the ``autonav`` commands do; a finished run
writes its table as ``OUT/table.md`` and its numbers as ``OUT/results.json`` (strict JSON: NaN as null),
atomically, and says where. Scripts do not import each other: what two of them share lives in the package.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from autonav.errors import AutonavError
from autonav.utils.files import atomic_write_bytes, atomic_write_json
from autonav.utils.json_data import json_safe

Args = TypeVar("Args")


def run_main(prog: str, run: Callable[[Args], int], args: Args,
             errors: tuple[type[BaseException], ...] = (AutonavError,)) -> int:
    """``run(args)``'s exit status; an ``errors`` exception is one line ``prog: error: ...`` and status 2."""
    try:
        return run(args)
    except errors as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2


def write_report(out: Path, table: str | None, results: Any, *, tag: str = "",
                 also: Sequence[str | Path] = ()) -> list[Path]:
    """Write ``out/table{tag}.md`` (unless ``table`` is None) and ``out/results{tag}.json`` (through
    :func:`~autonav.utils.json_data.json_safe`), then print ``wrote ...`` naming them and ``also`` (plots)."""
    written = []
    if table is not None:
        written.append(out / f"table{tag}.md")
        atomic_write_bytes(written[-1], table.encode())
    written.append(out / f"results{tag}.json")
    atomic_write_json(written[-1], json_safe(results))
    print(f"wrote {', '.join(str(p) for p in [*written[:1], *also, *written[1:]])}")
    return written


__all__ = ["run_main", "write_report"]
