"""The DSAC agent's measurements (issue 31, seed imitating-shortest-paths-dsac): path length on trained targets,
convergence against env steps, and the new-target grid, over seeds with 95% CIs.

    python benchmarks/evidence/dsac.py --scale small --seeds 3 --out runs/dsac-evidence
    python benchmarks/evidence/dsac.py --scale full --seeds 3 --out runs/dsac-full --ray    # the full study

Studies (``--studies``, runner :mod:`autonav.bench.dsac`), each trial a `autonav retrain --agent dsac` folder
under ``OUT`` that resumes, its scores cached:

* ``nav``: on the config's scenes and targets (``searches/dsac.yaml``: the seed's 4 scenes x 5 targets), DAgger
  with feed-forward heads, with LSTM heads, DAgger + symmetry and A2C from scratch (``--methods``). Table: path
  length in steps against the expert's shortest path, SPL and Success on held-out starts (seed Tables 1, 3), the
  paired LSTM - feed-forward difference, and the convergence table: the env steps DAgger needs to reach A2C's
  final path length, against A2C's own (the seed's "50x"), and whether A2C reaches DAgger's final one at all;
  ``curves.png`` plots validation path length against env steps.
* ``grid``: on one scene, DAgger with and without symmetry trained on 1, 2, 4, 8 targets and scored on new targets
  1, 2, 4, 8 actions from a trained one: success within the step limit (500), with the paired difference.

``--scale`` picks the budgets (:data:`autonav.bench.dsac.SCALES`; ``small`` proves the pipeline in minutes,
``full`` is the study); ``--set KEY=VALUE`` overrides any config key for every trial. Without ``--arch`` the
trunk is SplitNet's encoder at the config's image size. Writes ``OUT/table.md``, ``OUT/results.json`` and
``OUT/curves.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from autonav.utils.bench import run_main, write_report

REPO = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    from autonav.bench.dsac import NAV_METHODS, SCALES
    from autonav.utils.trials import add_ray_arguments

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n".join(__doc__.splitlines()[2:5]))
    parser.add_argument("--config", type=Path, default=REPO / "searches" / "dsac.yaml",
                        help="experiment YAML with a dsac: section (default searches/dsac.yaml)")
    parser.add_argument("--arch", type=Path, default=None, help="trunk architecture JSON (default: SplitNet's)")
    parser.add_argument("--scale", choices=sorted(SCALES), default="small")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--studies", default="nav,grid", help="comma-separated: nav, grid")
    parser.add_argument("--methods", default=",".join(NAV_METHODS), help=f"nav methods ({', '.join(NAV_METHODS)})")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key in every trial (repeatable)")
    parser.add_argument("--out", type=Path, required=True)
    add_ray_arguments(parser, "the trials")
    args = parser.parse_args(argv)
    return run_main("dsac", _run, args)


def _arch(args: argparse.Namespace) -> Path:
    """The trunk's architecture file: ``--arch``, or SplitNet's encoder at the config's image size."""
    from autonav.experiment import load_experiment_config
    from autonav.search_space import baseline_architecture, save_architecture

    if args.arch is not None:
        return args.arch
    config = load_experiment_config(args.config, args.overrides)
    path = args.out / "splitnet.json"
    if not path.is_file():
        save_architecture(baseline_architecture(4, (config.sim.height, config.sim.width)), path,
                          feature_dim=config.encoder.feature_dim)
    return path


def _run(args: argparse.Namespace) -> int:
    import time

    from autonav.bench.dsac import NAV_METHODS, grid_table, nav_table, plan, run_trial
    from autonav.errors import ConfigError
    from autonav.utils.trials import check_ray, run_trials

    studies = [s.strip() for s in args.studies.split(",") if s.strip()]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if not studies or any(s not in ("nav", "grid") for s in studies):
        raise ConfigError(f"--studies: expected nav and/or grid, got {args.studies!r}")
    unknown = [m for m in methods if m not in NAV_METHODS]
    if unknown or not methods:
        raise ConfigError(f"--methods: unknown method {unknown[0] if unknown else args.methods!r} "
                          f"(known: {', '.join(NAV_METHODS)})")
    if args.seeds < 1:
        raise ConfigError(f"--seeds: expected >= 1, got {args.seeds}")
    check_ray(args.ray)
    args.out.mkdir(parents=True, exist_ok=True)
    arch = _arch(args)
    trials = plan(str(args.config), str(arch), args.scale, list(range(args.seeds)), methods, studies,
                  args.overrides, args.out)
    started = time.perf_counter()
    results = run_trials(trials, run_trial, args.ray, args.max_retries, cpus_per_trial=args.trial_cpus)
    seconds = time.perf_counter() - started
    train = sum(r["train_seconds"] for r in results) / 60
    scoring = sum(r["eval_seconds"] for r in results) / 60
    lines = [f"# DSAC evidence ({args.scale} scale, {args.seeds} seeds, config {args.config})", "",
             f"{len(trials)} trials, {seconds / 60:.1f} min wall (training {train:.1f} min, scoring {scoring:.1f} "
             "min, summed over trials; a resumed trial counts only what this call ran).", ""]
    summary = {}
    if "nav" in studies:
        nav_lines, summary["nav"] = nav_table(results)
        lines += [*nav_lines, ""]
    if "grid" in studies:
        grid_lines, summary["grid"] = grid_table(results, _grid_limit(args, trials))
        lines += [*grid_lines, ""]
    plot = _plot(results, args.out / "curves.png") if "nav" in studies else None
    text = "\n".join(lines) + "\n"
    print(text)
    write_report(args.out, text, {"scale": args.scale, "seeds": args.seeds, "config": str(args.config),
                                  "overrides": args.overrides, "summary": summary, "trials": results,
                                  "seconds": seconds}, also=[plot] if plot else ())
    return 0


def _grid_limit(args: argparse.Namespace, trials: list) -> int:
    from autonav.experiment import load_experiment_config

    grid = next((t.args for t in trials if t.args.study == "grid"), None)
    return load_experiment_config(args.config, grid.overrides).dsac.task.max_steps if grid else 0


def _plot(results: list, path: Path) -> Path | None:
    """Validation path length against training env steps, one line per nav trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nav = [r for r in results if r["study"] == "nav" and r["curve"]]
    if not nav:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    colours = {"dagger": "C0", "dagger-lstm": "C1", "dagger-sym": "C2", "a2c": "C3"}
    for r in nav:
        xs, ys = [p["env_steps"] for p in r["curve"]], [p["steps"] for p in r["curve"]]
        ax.plot(xs, ys, marker="o", ms=3, color=colours.get(r["method"], "k"), alpha=0.8,
                label=r["method"] if r["seed"] == 0 else None)
    ax.set_xscale("log")
    ax.set_xlabel("training env steps")
    ax.set_ylabel("validation path length (steps)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
