"""PPO's learning curve: validation SPL against PPO env steps, one line per retrain (the seed's Fig. 4, top).

    python benchmarks/evidence/ppo_curve.py runs/compare/runs/baseline/seed0 runs/compare/runs/searched-S/seed0 \\
        [--label SplitNet --label searched] [--out runs/ppo-curve]

Reads each retrain folder's ``ppo/validation.json`` (written as PPO validates, every ``retrain.validation.
ppo_every`` updates; update 0 is the DAgger or BC start) and draws validation SPL and Success against the
env steps, the start as a dashed line. ``table.md`` lists, per run, the start's SPL, the best SPL and the
steps where it was reached, and the last SPL: where the gain saturates or turns.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from autonav.errors import ConfigError
from autonav.utils.bench import run_main, write_report


def read_curve(run: Path) -> list[dict[str, Any]]:
    """The validations of ``run``'s PPO stage in step order; a one-line error when there are none."""
    path = run / "ppo" / "validation.json"
    if not path.is_file():
        raise ConfigError(f"{path}: missing; pass retrain folders whose PPO stage has validated")
    try:
        rows = json.loads(path.read_text())
    except ValueError:
        raise ConfigError(f"{path}: not valid JSON") from None
    if not isinstance(rows, list) or not rows or not all("global_step" in r and "spl" in r for r in rows):
        raise ConfigError(f"{path}: expected a list of validations with global_step and spl")
    return sorted(rows, key=lambda r: int(r["global_step"]))


def summarize(label: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    start = rows[0]
    best = max(rows, key=lambda r: (r["spl"], -int(r["global_step"])))
    return {"label": label, "start_spl": start["spl"], "best_spl": best["spl"], "best_step": int(best["global_step"]),
            "last_spl": rows[-1]["spl"], "last_step": int(rows[-1]["global_step"]), "points": len(rows)}


def plot(curves: dict[str, list[dict[str, Any]]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for ax, metric in zip(axes, ("spl", "success")):
        for label, rows in curves.items():
            steps = [int(r["global_step"]) for r in rows]
            values = [r.get(metric, float("nan")) for r in rows]
            line, = ax.plot(steps, values, marker="o", markersize=3, label=label)
            ax.axhline(values[0], color=line.get_color(), linestyle="--", linewidth=0.8)
        ax.set_xlabel("PPO env steps")
        ax.set_ylabel(f"validation {'SPL' if metric == 'spl' else 'Success'}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    labels = args.label or [f"{r.parent.name}/{r.name}" if r.name.startswith("seed") else r.name for r in args.runs]
    if len(labels) != len(args.runs):
        raise ConfigError(f"--label: {len(labels)} labels for {len(args.runs)} runs")
    curves = {label: read_curve(run) for label, run in zip(labels, args.runs)}
    rows = [summarize(label, c) for label, c in curves.items()]
    lines = ["| run | start SPL | best SPL | at step | last SPL | at step | validations |",
             "| --- | --: | --: | --: | --: | --: | --: |"]
    lines += [f"| {r['label']} | {r['start_spl']:.3f} | {r['best_spl']:.3f} | {r['best_step']} | {r['last_spl']:.3f} | "
              f"{r['last_step']} | {r['points']} |" for r in rows]
    table = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    figure = plot(curves, args.out / "ppo_curve.png")
    print(table)
    write_report(args.out, table, {"runs": [str(r) for r in args.runs], "summary": rows, "curves": curves},
                 also=[figure])
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="retrain folders with a validated PPO stage")
    parser.add_argument("--label", action="append", help="a label per run, in order (default: the folder names)")
    parser.add_argument("--out", type=Path, default=Path("runs/ppo-curve"))
    return run_main("ppo_curve", run, parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
