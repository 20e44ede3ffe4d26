"""Compare two run folders file by file: every tensor bitwise, JSON exactly.

    python benchmarks/tools/compare_run_folders.py RUN_A RUN_B aux/encoder.pt bc/agent.pt bc/validation.json ...

For checking that a refactor left results unchanged: run the same command (same config, seed and thread
count) on the code before and after it, then compare the two output folders here. Checkpoints are read
with ``weights_only=True``; a file missing on either side is reported, not skipped silently. Exit status 1
if anything differs.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch


def tensors(obj: Any, prefix: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """Every tensor inside a loaded checkpoint, with its path of keys."""
    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, dict):
        for key, value in obj.items():
            yield from tensors(value, f"{prefix}.{key}")
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            yield from tensors(value, f"{prefix}[{i}]")


def compare(a: Path, b: Path) -> tuple[bool, str]:
    """Whether two files hold the same results, and a one-line account."""
    if a.suffix == ".json":
        same = json.loads(a.read_text()) == json.loads(b.read_text())
        return same, "equal" if same else "DIFFER"
    ta = dict(tensors(torch.load(a, map_location="cpu", weights_only=True)))
    tb = dict(tensors(torch.load(b, map_location="cpu", weights_only=True)))
    common = sorted(set(ta) & set(tb))
    differ = [k for k in common if ta[k].shape != tb[k].shape or not torch.equal(ta[k], tb[k])]
    only = sorted(set(ta) ^ set(tb))
    text = f"{len(common)} tensors, {len(differ)} differ{f' (first: {differ[0]})' if differ else ''}"
    if only:
        text += f", {len(only)} on one side only (first: {only[0]})"
    return not differ and not only, text


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_a", type=Path)
    parser.add_argument("run_b", type=Path)
    parser.add_argument("files", nargs="+", help="paths relative to both folders")
    args = parser.parse_args()
    all_same = True
    for rel in args.files:
        a, b = args.run_a / rel, args.run_b / rel
        missing = [str(p) for p in (a, b) if not p.is_file()]
        if missing:
            same, text = len(missing) == 2, f"missing: {', '.join(missing)}"
        else:
            same, text = compare(a, b)
        all_same &= same
        print(f"{rel}: {text}")
    print("same results" if all_same else "DIFFERENT results")
    return 0 if all_same else 1


if __name__ == "__main__":
    raise SystemExit(main())
