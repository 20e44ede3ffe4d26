"""Does the search beat chance, and do two seeds agree?

    python benchmarks/evidence/search_evidence.py runs/quick-seed0 runs/quick-seed1 [--random 20]

For each finished search folder, reload the frozen supernet (Stage 1), the policy and β (Stage 2) and the
demonstrations, and evaluate the D_V behavioural-cloning loss of the derived architecture α* and of
``--random`` uniformly random architectures through the same supernet and policy (single path each).
Prints α*'s rank among them, then how far the runs' α* agree (layer by layer) and how close their final
softmax(β) are. Run the searches first, e.g.
``autonav search --config searches/quick.yaml --out runs/quick-seed1 --seed 1``, or let
``benchmarks/evidence/repeat_search.py`` run the searches (as Ray trials with ``--ray``) and this evaluation per seed.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch

from autonav.bench.search_evidence import evaluate_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished `autonav search` output folders")
    parser.add_argument("--random", type=int, default=20, help="random architectures per run (default: 20)")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)

    results = [evaluate_run(run, args.random) for run in args.runs]
    print(f"{'run':<28} {'seed':>4}  {'derived':<18} {'D_V loss':>9} {'random median':>13} {'rank':>8} "
          f"{'SplitNet path':>13}")
    for r in results:
        base = "-" if r["baseline_val_bc_loss"] is None else f"{r['baseline_val_bc_loss']:.4f}"
        print(f"{Path(r['run']).name:<28} {r['seed']:>4}  {r['arch']:<18} {r['derived_val_bc_loss']:>9.4f} "
              f"{r['random_median_val_bc_loss']:>13.4f} {r['rank']:>4} of {r['of']} {base:>13}")
    beats = sum(r["derived_val_bc_loss"] < r["random_median_val_bc_loss"] for r in results)
    print(f"derived better than the median random architecture in {beats} of {len(results)} runs")
    if len(results) >= 2:
        a, b = results[0], results[1]
        same = [x == y for x, y in zip(a["ops"], b["ops"])]
        l1 = [sum(abs(p - q) for p, q in zip(pa, pb)) for pa, pb in zip(a["probs"], b["probs"])]
        print(f"seeds {a['seed']} and {b['seed']}: {sum(same)} of {len(same)} layers agree "
              f"({a['arch']} vs {b['arch']}); L1 distance of softmax(beta) per layer "
              f"{', '.join(f'{v:.3f}' for v in l1)} (mean {statistics.mean(l1):.3f})")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
