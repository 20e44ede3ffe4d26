"""How much sharing prefixes saves when a search scores paths: one by one against the prefix tree, side by side.

    python benchmarks/speed/path_scores_speed.py runs/quick [--prefix 4 2] [--out runs/path-scores-speed]

Scores the paths of S under ``--prefix`` (default: the 25 paths that start with c7-c3) through a finished
search's frozen supernet and policy twice in one run: each path alone (``bc_validation_loss``, what
``search.derive: evolution`` does) and all of them through :func:`autonav.search.path_scores.score_every_path`
(what ``search.derive: exhaustive`` does). Prints seconds per path for each, their ratio, and the largest
difference between the two scores (0: the same numbers).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from autonav.utils.bench import run_main, write_report


def run(args: argparse.Namespace) -> int:
    import torch

    from autonav.search.path_scores import score_every_path
    from autonav.search.trained import load_trained_search

    torch.set_num_threads(1)
    search = load_trained_search(args.run)
    cfg = search.config.search
    prefix = tuple(args.prefix)
    inside = lambda arch: arch[:len(prefix)] == prefix  # noqa: E731 - the paths this run scores
    began = time.perf_counter()
    shared = score_every_path(search.supernet, search.policy, search.val, cfg.chunk_len, cfg.lanes, cfg.feature_source,
                              skip=lambda a: not inside(a))
    tree_s = time.perf_counter() - began
    began = time.perf_counter()
    alone = {arch: search.loss(arch) for arch in shared}
    alone_s = time.perf_counter() - began
    n = len(shared)
    worst = max(abs(shared[a] - alone[a]) for a in shared)
    cpu = _cpu_model()
    table = (f"{n} paths under prefix {list(prefix)} of {args.run} ({len(search.val.demos)} D_V demonstrations), "
             f"1 thread, CPU {cpu}, load {os.getloadavg()[0]:.1f}\n\n"
             "| scoring | s per path |\n| --- | --: |\n"
             f"| each path alone | {alone_s / n:.2f} |\n| prefix tree | {tree_s / n:.2f} |\n\n"
             f"ratio alone / tree: {alone_s / tree_s:.2f}x; largest score difference {worst:.2e}\n")
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    write_report(args.out, table, {"paths": n, "alone_s": alone_s, "tree_s": tree_s, "max_abs_diff": worst})
    return 0


def _cpu_model() -> str:
    """The CPU's model name (every timing is quoted beside it), from /proc/cpuinfo where there is one."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a finished `autonav search` folder")
    parser.add_argument("--prefix", type=int, nargs="*", default=[4, 2], help="score the paths starting so")
    parser.add_argument("--out", type=Path, default=Path("runs/path-scores-speed"))
    return run_main("path_scores_speed", run, parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
