"""Does the search beat chance, and do two seeds agree?

    python benchmarks/search_evidence.py runs/quick-seed0 runs/quick-seed1 [--random 20]

For each finished search folder, reload the frozen supernet (Stage 1), the policy and β (Stage 2) and the
demonstrations, and evaluate the D_V behavioural-cloning loss of the derived architecture α* and of
``--random`` uniformly random architectures through the same supernet and policy (single path each).
Prints α*'s rank among them, then how far the runs' α* agree (layer by layer) and how close their final
softmax(β) are. Run the searches first, e.g.
``autonav search --config searches/quick.yaml --out runs/quick-seed1 --seed 1``, or let
``benchmarks/repeat_search.py`` run the searches (as Ray trials with ``--ray``) and this evaluation per seed.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch
import yaml

from autonav.config import from_dict
from autonav.search.bc_search import NUM_ACTIONS, bc_validation_loss, compare_with_random
from autonav.experiment import ExperimentConfig
from autonav.policy.demos import load_demonstrations, split_demonstrations
from autonav.policy.recurrent import POINTGOAL_DIM, RecurrentPolicy
from autonav.search_space import baseline_architecture, build_supernet, load_architecture
from autonav.utils.checkpoint import load_checkpoint


def evaluate_run(run: Path, num_random: int) -> dict:
    """α*, its D_V loss, rank among ``num_random`` random architectures and softmax(β) of a finished search."""
    config = from_dict(ExperimentConfig, yaml.safe_load((run / "config.yaml").read_text()))
    sim, cfg = config.sim, config.search
    supernet = build_supernet(config.encoder.space, 4, config.encoder.feature_dim, (sim.height, sim.width))
    supernet.load_state_dict(load_checkpoint(run / "stage1" / "encoder.pt")["model"])
    state = load_checkpoint(run / "stage2" / "checkpoint.pt")
    with torch.no_grad():
        for b, saved in zip(supernet.arch_parameters(), state["beta"]):
            b.copy_(saved)
    policy = RecurrentPolicy(supernet.feature_dim, POINTGOAL_DIM, NUM_ACTIONS, cfg.hidden_size)
    policy.load_state_dict(state["policy"])
    policy.eval()
    _, val = split_demonstrations(load_demonstrations(run / "data" / "demos"), config.demos.val_fraction,
                                  config.demos.split_by_scene, config.seed)
    arch = load_architecture(run / "architecture.json")
    assert tuple(arch.indices) == supernet.derive(), f"{run}: architecture.json does not match the final beta"
    cmp = compare_with_random(supernet, policy, supernet.derive(), val, num_random, config.seed + 1000,
                              cfg.chunk_len, cfg.lanes)
    baseline = None
    if config.encoder.space == "S":  # SplitNet's encoder is a path of S: where does it stand?
        baseline, _ = bc_validation_loss(supernet, policy, baseline_architecture(4, 64).indices, val,
                                         cfg.chunk_len, cfg.lanes)
    return {"run": str(run), "seed": config.seed, "arch": arch.to_string(), "ops": list(arch.ops),
            "probs": [p.tolist() for p in supernet.arch_probabilities()], "baseline_val_bc_loss": baseline,
            **cmp.to_dict()}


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
