"""Repeated searches: one `autonav search` per seed, then how far the seeds' α* agree and beat chance.

    python benchmarks/evidence/repeat_search.py --config searches/quick.yaml --seeds 0 1 2 --out runs/repeat \\
        [--random 20] [--ray [ADDRESS]] [--max-retries N] [--trial-cpus C] [--no-progress]

Each seed is a trial (:mod:`autonav.utils.trials`) in ``OUT/seed<N>``: the ordinary search entry point
(:func:`autonav.search.pipeline.run_search`, ``resume=True``, the config's seed replaced as ``autonav
search --seed`` does), then :func:`autonav.bench.search_evidence.evaluate_run` (D_V loss of α* and
its rank among ``--random`` uniformly random architectures through the same supernet and policy), written
to ``OUT/seed<N>/repeat_evidence.json``. Without ``--ray`` the trials run one after another here; ``--ray``
runs them as tasks on a Ray started on this machine, ``--ray ADDRESS`` on that cluster (whose nodes must
see ``--out``); a trial whose worker dies is retried (``--max-retries``) and every stage resumes from its
files. The table is assembled from the seed folders: a rerun skips the seeds whose evidence is there
(same config, same ``--random``) and resumes the others.

Writes ``OUT/table.md`` (per seed: α*, its D_V loss, the random median, its rank; per layer: each seed's
op and how many seeds agree) and ``OUT/results.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from collections import Counter
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import torch

from autonav.bench.search_evidence import evaluate_run
from autonav.config import to_dict
from autonav.errors import AutonavError
from autonav.experiment import ExperimentConfig, load_experiment_config
from autonav.search.pipeline import run_search, search_config_difference
from autonav.utils.bench import run_main, write_report
from autonav.utils.files import atomic_write_json
from autonav.utils.run_folder import claim_run_folder
from autonav.utils.json_data import json_plain
from autonav.utils.trials import (
    Trial,
    add_ray_arguments,
    check_ray,
    ray_session,
    run_trials,
    ship_by_value,
)

EVIDENCE = "repeat_evidence.json"
"""A seed folder's finished-trial record: the config it ran, ``--random``, and :func:`evaluate_run`'s result."""


@dataclass(frozen=True)
class SearchJob:
    """What one seed's trial needs: the config (seed still the file's), the seed, the random-arch count."""

    config: ExperimentConfig
    seed: int
    num_random: int
    progress: bool = False

    def seeded(self) -> ExperimentConfig:
        """The config with this trial's seed, as ``autonav search --seed`` builds it."""
        return dataclasses.replace(self.config, seed=self.seed)


def read_evidence(out: Path, job: SearchJob) -> dict[str, Any] | None:
    """The evaluation a finished trial left in ``out``, or None if it is missing or was made for another
    config or ``--random`` (so the trial runs again, and the search refuses a folder of another config)."""
    path = out / EVIDENCE
    if not path.is_file():
        return None
    saved = json.loads(path.read_text())
    if saved.get("random") != job.num_random:
        return None
    if search_config_difference(saved.get("config"), job.seeded()) is not None:
        return None
    return saved["result"]


def search_trial(trial: Trial) -> None:
    """One seed, here or in a Ray worker: the search (resumed from the folder), then its evaluation."""
    job: SearchJob = trial.args
    if read_evidence(trial.out, job) is not None:
        print(f"  seed {job.seed}: finished earlier, skipped", flush=True)
        return
    started = time.perf_counter()
    config = job.seeded()
    with claim_run_folder(trial.out, "search"):  # one run per folder, as `autonav search` claims it
        run_search(config, trial.out, resume=True, progress=job.progress)
        result = evaluate_run(trial.out, job.num_random)
        atomic_write_json(trial.out / EVIDENCE, {"config": json_plain(to_dict(config)), "random": job.num_random,
                                                 "result": result})
    print(f"  seed {job.seed}: searched and evaluated in {time.perf_counter() - started:.0f} s", flush=True)


def collect(trials: list[Trial]) -> list[dict[str, Any]]:
    """Every seed's evaluation, read from its trial folder (an error names a folder that did not finish)."""
    results = []
    for trial in trials:
        result = read_evidence(trial.out, trial.args)
        if result is None:
            raise AutonavError(f"{trial.out}: no {EVIDENCE} for this config (the trial did not finish; rerun to "
                               "resume it)")
        results.append(result)
    return results


def agreement(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Layer by layer, how many seeds chose the most common op; pairwise, layers agreeing and L1 of softmax(β)."""
    layers = list(zip(*(r["ops"] for r in results)))
    per_layer = [Counter(ops).most_common(1)[0][1] for ops in layers]
    pairs = []
    for a, b in combinations(results, 2):
        same = sum(x == y for x, y in zip(a["ops"], b["ops"]))
        l1 = [sum(abs(p - q) for p, q in zip(pa, pb)) for pa, pb in zip(a["probs"], b["probs"])]
        pairs.append({"seeds": [a["seed"], b["seed"]], "same_layers": same, "l1_mean": statistics.mean(l1)})
    return {"layers": len(layers), "modal_count": per_layer, "unanimous": sum(n == len(results) for n in per_layer),
            "pairs": pairs}


def _loss(value: float | None) -> str:
    return "-" if value is None else f"{value:.4f}"


def markdown(results: list[dict[str, Any]], agree: dict[str, Any], header: str) -> str:
    """The table: one row per seed, then the layer-by-layer agreement of their α*."""
    lines = [header, "", "| Seed | α* | D_V loss | Random median | Rank | SplitNet path |",
             "| --: | --- | --: | --: | --: | --: |"]
    for r in results:
        lines.append(f"| {r['seed']} | `{r['arch']}` | {_loss(r['derived_val_bc_loss'])} | "
                     f"{_loss(r['random_median_val_bc_loss'])} | {r['rank']} of {r['of']} | "
                     f"{_loss(r['baseline_val_bc_loss'])} |")
    beats = sum(r["random_median_val_bc_loss"] is not None
                and r["derived_val_bc_loss"] < r["random_median_val_bc_loss"] for r in results)
    lines += ["", f"α* beats the median random architecture in {beats} of {len(results)} seeds (rank 1 = lowest "
              "D_V loss; the SplitNet path is `S:c7-c3-c3-c3` through the same supernet, space S only).", "",
              "| Layer | " + " | ".join(f"seed {r['seed']}" for r in results) + " | Agree |",
              "| --: | " + " | ".join(":-:" for _ in results) + " | --: |"]
    for layer, count in enumerate(agree["modal_count"]):
        ops = " | ".join(r["ops"][layer] for r in results)
        lines.append(f"| {layer} | {ops} | {count} of {len(results)} |")
    pairs = "; ".join(f"seeds {p['seeds'][0]} and {p['seeds'][1]}: {p['same_layers']} of {agree['layers']} layers, "
                      f"L1 of softmax(β) {p['l1_mean']:.3f} per layer" for p in agree["pairs"])
    lines += ["", f"All seeds agree on {agree['unanimous']} of {agree['layers']} layers. Pairwise: {pairs or '-'}."]
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path("searches/quick.yaml"), help="search YAML")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="search seeds (default 0 1 2)")
    parser.add_argument("--out", type=Path, default=Path("runs/repeat"), help="seed folders go to OUT/seed<N>")
    parser.add_argument("--random", type=int, default=20, help="random architectures per seed (default 20)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_ray_arguments(parser, "the seeds")
    args = parser.parse_args(argv)
    args.out = args.out.resolve()  # Ray workers may start elsewhere
    args.seeds = list(dict.fromkeys(args.seeds))
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    return run_main("repeat_search", _run, args)


def _run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    check_ray(args.ray)  # a missing Ray or an unreachable address stops the run before any work
    config = load_experiment_config(args.config)
    trials = [Trial(f"seed{seed}", args.out / f"seed{seed}",
                    SearchJob(config, seed, args.random, progress=not args.no_progress)) for seed in args.seeds]
    where = "sequentially" if args.ray is None else f"on Ray ({args.ray})"
    print(f"{len(trials)} search trial(s) {args.seeds}, {where}", flush=True)
    with ray_session(args.ray) as ray:
        if ray is not None:  # by value, so that a test's stand-ins for run_search / evaluate_run reach the workers
            ship_by_value(sys.modules[__name__])
        run_trials(trials, search_trial, args.ray, args.max_retries, cpus_per_trial=args.trial_cpus)
    results = collect(trials)
    agree = agreement(results)
    header = (f"# Repeated searches ({args.config})\n\n{len(results)} seed(s) {args.seeds}; each α* against "
              f"{args.random} uniformly random architectures on D_V. Wall time {time.perf_counter() - started:.0f} s.")
    table = markdown(results, agree, header)
    print(table)
    write_report(args.out, table, {"config": str(args.config), "seeds": args.seeds, "random": args.random,
                                   "runs": results, "agreement": agree})
    return 0
