"""Stage 1 benchmark: held-out auxiliary metrics of supernet paths and of the baseline encoder.

Collects ``train`` frames and held-out ``val`` frames (reused if already collected), trains the space-S
supernet with SPOS and, separately, SplitNet's baseline encoder with the same loop and budget, then
evaluates on the ``val`` frames: depth L1 against a constant predictor (the training set's mean depth;
goal: >= 30 % lower), normals mean angular error, egomotion accuracy over 3 actions (goal: >= 0.8), for
several uniformly sampled supernet paths and for the baseline. Prints a table and writes ``results.json``.

    python benchmarks/evidence/auxiliary_eval.py                 # quick CPU budget, 64x64 RGB-D
    python benchmarks/evidence/auxiliary_eval.py --budget large  # more scenes, frames and steps

Variants of Stage 1 are compared on the same frames and budget by running it once per variant, e.g.
``--precision fp32 --decoder-bilinear-levels 0`` against ``--precision bf16 --decoder-bilinear-levels 1``
(``--skip-supernet --iterations 300`` for a short baseline-only comparison); each variant trains into
its own folder, so the runs do not resume each other.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from autonav.auxiliary import AuxiliaryConfig, collect_frames, evaluate_auxiliary, train_auxiliary
from autonav.auxiliary.evaluate import training_mean_depth
from autonav.auxiliary.trainer import distinct_paths
from autonav.config import to_dict
from autonav.data.shards import FrameShards
from autonav.policy import IN_CHANNELS
from autonav.search_space import baseline_architecture, build_encoder, build_supernet
from autonav.utils.checkpoint import atomic_write_json


@dataclass(frozen=True)
class Budget:
    train_scenes: int
    train_frames: int
    val_scenes: int
    val_frames: int
    iterations: int


BUDGETS = {
    # quick: about 4 minutes of training per model on a lightly loaded 2-core CPU
    "quick": Budget(train_scenes=8, train_frames=4096, val_scenes=4, val_frames=1024, iterations=500),
    "large": Budget(train_scenes=32, train_frames=16384, val_scenes=8, val_frames=2048, iterations=3000),
}


def _row(name: str, arch: str, m: dict[str, float], seconds: float) -> str:
    return (f"{name:<10} {arch:<40} {m['depth_l1_m']:>8.3f} {m['depth_l1_const_m']:>8.3f} "
            f"{100 * m['depth_gain']:>6.1f}% {m['normals_deg']:>8.1f} {m['egomotion_acc']:>7.3f} "
            f"{m['reconstruction_l1']:>7.3f} {m['train_loss']:>7.3f} {seconds:>7.0f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", choices=sorted(BUDGETS), default="quick")
    parser.add_argument("--out", type=Path, default=Path("runs/auxiliary_eval"))
    parser.add_argument("--paths", type=int, default=3, help="supernet paths to evaluate")
    parser.add_argument("--iterations", type=int, default=None, help="override the budget's step count")
    parser.add_argument("--workers", type=int, default=2, help="collection processes")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--feature-dim", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-baseline", action="store_true")
    parser.add_argument("--skip-supernet", action="store_true")
    parser.add_argument("--train-seed", type=int, default=None,
                        help="seed of training only (default --seed): same frames, another run, for the noise")
    parser.add_argument("--precision", choices=("auto", "bf16", "fp32"), default=AuxiliaryConfig.precision)
    parser.add_argument("--decoder-bilinear-levels", type=int, default=AuxiliaryConfig.decoder_bilinear_levels)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    budget = BUDGETS[args.budget]
    iterations = args.iterations or budget.iterations
    root = args.out / args.budget

    t0 = time.time()
    train = FrameShards(collect_frames(root / "frames_train", "train", budget.train_scenes, budget.train_frames,
                                       args.image_size, args.workers, args.seed))
    val = FrameShards(collect_frames(root / "frames_val", "val", budget.val_scenes, budget.val_frames,
                                     args.image_size, args.workers, args.seed + 1))
    collect_s = time.time() - t0
    mean_depth = training_mean_depth(train)
    train_seed = args.seed if args.train_seed is None else args.train_seed
    config = AuxiliaryConfig(iterations=iterations, checkpoint_every=max(100, iterations // 5), log_every=20,
                             seed=train_seed, precision=args.precision,
                             decoder_bilinear_levels=args.decoder_bilinear_levels)
    variant = f"{args.precision}-bl{args.decoder_bilinear_levels}-it{iterations}"
    variant += f"-s{train_seed}" if train_seed != args.seed else ""
    eval_kw: dict[str, Any] = dict(mean_depth=mean_depth, max_frames=None, batch_size=64,
                                   mask_collisions=config.mask_collisions, grid_frames=6)
    rows: list[dict[str, Any]] = []

    if not args.skip_supernet:
        torch.manual_seed(train_seed)
        supernet = build_supernet("S", IN_CHANNELS, args.feature_dim, args.image_size)
        t = time.time()
        sup = train_auxiliary(supernet, config, train, root / f"supernet-{variant}", resume=True)
        sup_s = time.time() - t
        for j, path in enumerate(distinct_paths(supernet, args.paths, train_seed + 17)):
            metrics = evaluate_auxiliary(sup.model, sup.heads, val, arch=path, calibration=train,
                                         calibration_batches=config.bn_calibration_batches,
                                         grid_path=root / f"supernet-{variant}" / f"val_grid_path{j}.png", **eval_kw)
            ops = "-".join(supernet.space.ops_of(path))
            rows.append({"model": "supernet", "arch": ops, "indices": path, "train_s": sup_s,
                         "train_loss": sup.losses["total"], **metrics})

    if not args.skip_baseline:
        torch.manual_seed(train_seed)
        arch = baseline_architecture(IN_CHANNELS, args.image_size)
        encoder = build_encoder(arch, args.feature_dim)
        t = time.time()
        base = train_auxiliary(encoder, config, train, root / f"baseline-{variant}", resume=True)
        base_s = time.time() - t
        grid = root / f"baseline-{variant}" / "val_grid.png"
        metrics = evaluate_auxiliary(base.model, base.heads, val, grid_path=grid, **eval_kw)
        rows.append({"model": "baseline", "arch": "-".join(arch.ops), "indices": list(arch.indices),
                     "train_s": base_s, "train_loss": base.losses["total"], **metrics})

    print(f"\nauxiliary_eval ({args.budget}): {budget.train_frames} train frames from {budget.train_scenes} scenes, "
          f"{val.num_frames} val frames from {budget.val_scenes} held-out scenes, {args.image_size}x"
          f"{args.image_size} RGB-D, {iterations} steps x {config.batch_size} pairs, collection {collect_s:.0f}s, "
          f"train mean depth {mean_depth:.3f} m; precision {args.precision}, decoder bilinear levels "
          f"{args.decoder_bilinear_levels}, {args.threads} threads, load avg {os.getloadavg()[0]:.2f}")
    print(f"{'model':<10} {'architecture':<40} {'depthL1':>8} {'constL1':>8} {'gain':>7} {'normals°':>8} "
          f"{'ego acc':>7} {'recon':>7} {'loss':>7} {'train s':>7}")
    for r in rows:
        print(_row(r["model"], r["arch"], r, r["train_s"]))
    ok = all(r["depth_gain"] >= 0.3 and r["egomotion_acc"] >= 0.8 for r in rows)
    print(f"goals (depth gain >= 30 %, egomotion acc >= 0.8) met by every row: {ok}")
    atomic_write_json(root / f"results-{variant}.json", {"budget": args.budget, "config": to_dict(config),
                                              "collect_s": collect_s, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
