"""Stage 1 step time: today's fp32 against bf16 + the hot-spot fixes, quiet and next to a busy process.

    python benchmarks/speed/stage1_speed.py [--steps 6] [--seconds 4] [--rounds 1] [--batch 32] [--size 64]
                                      [--variants ...] [--json out.json]

One step is what ``train_auxiliary`` does per iteration, without the data stream: SplitNet's baseline
encoder (``autonav export --baseline``) and all five heads on a fixed batch of 32 pairs at 64x64 RGB-D
(64 images through the encoder), the AN-Eq. 9 loss, backward, Adam. Variants, each in its own process
(``OMP_WAIT_POLICY`` is read by libgomp when torch loads, so it cannot change inside one):

* ``today``: fp32, ``F.cosine_similarity`` in the normals loss, NCHW convolutions, 2 threads, default
  (spinning) waits, full-resolution decoders -- the step before issue 12;
* ``+cosine``: the explicit-sum cosine and channels-last encoder input (``Encoder.channels_last``);
* ``+bf16``: and bf16 autocast (``precision: auto`` on this CPU), GroupNorm and losses in fp32;
* ``new``: and the thread policy (cores // 1 threads, ``OMP_WAIT_POLICY=PASSIVE``): today's
  ``AuxiliaryConfig`` defaults, decoders included;
* ``new-1thr``: the same at one thread; ``new-bl1``: with ``decoder_bilinear_levels: 1``; ``new-gn16``:
  GroupNorm left in bf16 (what keeping it in fp32 costs); ``today-1thr``, ``1thr-bl1``, ``1thr-gn16``:
  the same comparisons at one thread, where a loaded machine disturbs them least.

Each process times up to ``steps`` steps (at least 2, at most ``seconds`` once 2 are done) quiet, then
again with one busy 2-thread torch process beside it (a matmul loop with default waits, like another
training run). Rounds alternate the variants; medians are
printed with the ratio today / new for both conditions (issue 12's target: >= 2x in both) and the
load average before and after, since "quiet" means only that this benchmark adds no load of its own.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

VARIANTS: dict[str, dict[str, Any]] = {
    "today": {"precision": "fp32", "legacy_cosine": True, "threads": 2, "passive": False, "levels": 0,
              "nchw": True},
    "+cosine": {"precision": "fp32", "legacy_cosine": False, "threads": 2, "passive": False, "levels": 0},
    "+bf16": {"precision": "auto", "legacy_cosine": False, "threads": 2, "passive": False, "levels": 0},
    "new": {"precision": "auto", "legacy_cosine": False, "threads": None, "passive": True, "levels": None},
    "new-1thr": {"precision": "auto", "legacy_cosine": False, "threads": 1, "passive": True, "levels": None},
    "new-bl1": {"precision": "auto", "legacy_cosine": False, "threads": None, "passive": True, "levels": 1},
    "new-gn16": {"precision": "auto", "legacy_cosine": False, "threads": None, "passive": True, "levels": None,
                 "bf16_norms": True},
    "new-spin": {"precision": "auto", "legacy_cosine": False, "threads": None, "passive": False, "levels": None},
    "today-1thr": {"precision": "fp32", "legacy_cosine": True, "threads": 1, "passive": False, "levels": 0,
                   "nchw": True},
    "1thr-bl1": {"precision": "auto", "legacy_cosine": False, "threads": 1, "passive": True, "levels": 1},
    "1thr-gn16": {"precision": "auto", "legacy_cosine": False, "threads": 1, "passive": True, "levels": None,
                  "bf16_norms": True},
}
DEFAULT_VARIANTS = ["today", "+cosine", "+bf16", "new"]
"""Run by default (each process start costs seconds on a loaded machine); ``--variants`` adds the rest."""
BUSY = ("import os, torch\nparent = os.getppid()\ntorch.set_num_threads(2)\na = torch.randn(512, 512)\n"
        "while os.getppid() == parent:\n    a @ a\n")
"""The neighbour: a 2-thread process that never sleeps (default OpenMP waits), gone with its parent."""


# -- child: one variant ---------------------------------------------------------------------------------

def _legacy_normals_cosine(pred: Any, target: Any, valid: Any) -> Any:
    """The normals loss before issue 12: ``F.cosine_similarity`` over the channel axis."""
    import torch.nn.functional as F

    cos = F.cosine_similarity(pred.float(), target, dim=1, eps=1e-8)
    if valid.dim() == 4:
        valid = valid[:, 0]
    valid = valid.to(cos.dtype)
    return 1.0 - (cos * valid).sum() / valid.sum().clamp_min(1.0)


def _batch(size: int, image: int) -> Any:
    """A fixed batch of image-like pairs (smooth fields, not white noise)."""
    import torch
    import torch.nn.functional as F

    from autonav.auxiliary.batch import PairBatch

    g = torch.Generator().manual_seed(0)

    def smooth(c: int) -> torch.Tensor:
        coarse = torch.rand(size, 2 * c, 8, 8, generator=g)
        return F.interpolate(coarse, size=(image, image), mode="bilinear").view(size, 2, c, image, image)

    valid = torch.rand(size, 1, image, image, generator=g) > 0.05
    return PairBatch(rgb=smooth(3), depth=smooth(1), depth_valid=valid,
                     normals=F.normalize(torch.randn(size, 3, image, image, generator=g), dim=1), normals_valid=valid,
                     action=torch.randint(0, 3, (size,), generator=g), pair_valid=torch.ones(size, dtype=torch.bool))


def _time_steps(step: Any, steps: int, seconds: float) -> tuple[float, float]:
    """Wall and CPU ms per step over ``steps`` steps, or fewer (at least 2) once ``seconds`` have passed.

    CPU time sums all threads of the process, spinning included: on cores shared with other users it is
    the steadier figure, and the gap between CPU and wall time x threads shows the waiting."""
    t0, c0 = time.perf_counter(), time.process_time()
    done = 0
    while done < steps and (done < 2 or time.perf_counter() - t0 < seconds):
        step()
        done += 1
    return (time.perf_counter() - t0) / done * 1000.0, (time.process_time() - c0) / done * 1000.0


def child(variant: dict[str, Any], steps: int, seconds: float, batch_size: int, image: int) -> dict[str, Any]:
    """Time one variant quiet and beside the busy process; returns ms per step and the last loss."""
    import torch

    import autonav.auxiliary.heads as heads_module
    from autonav.auxiliary.config import AuxiliaryConfig
    from autonav.auxiliary.losses import total_loss
    from autonav.auxiliary.trainer import build_heads
    from autonav.policy import IN_CHANNELS
    from autonav.search_space import baseline_architecture, build_encoder
    from autonav.utils.precision import autocast_context, fp32_modules, resolve_precision
    from autonav.utils.threads import configure_threads

    if variant["legacy_cosine"]:
        heads_module.normals_cosine = _legacy_normals_cosine  # what AuxiliaryHeads.losses called before
    threads = configure_threads(processes=1, threads=variant["threads"])
    levels = AuxiliaryConfig.decoder_bilinear_levels if variant["levels"] is None else variant["levels"]
    config = AuxiliaryConfig(precision=variant["precision"], decoder_bilinear_levels=levels)
    precision = resolve_precision(config.precision)
    torch.manual_seed(0)
    encoder = build_encoder(baseline_architecture(IN_CHANNELS, image), 256)
    heads = build_heads(encoder, config, (image, image))
    optimizer = torch.optim.Adam(list(encoder.parameters()) + list(heads.parameters()), lr=config.lr)
    batch = _batch(batch_size, image)
    last: list[float] = []
    encoder.channels_last = not variant.get("nchw", False)  # before issue 12: plain NCHW convolutions

    norms = () if variant.get("bf16_norms") else (encoder, heads)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        with autocast_context(precision, "cpu"), fp32_modules(*norms):
            out = encoder(batch.encoder_input())
            losses = heads.losses(out.feature_map, out.feature, batch)
        loss = total_loss(losses, config.weights)
        loss.backward()
        optimizer.step()
        last[:] = [float(loss.detach())]

    step()  # warm-up: oneDNN picks and caches its kernels
    quiet, quiet_cpu = _time_steps(step, steps, seconds)
    busy_env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    neighbour = subprocess.Popen([sys.executable, "-c", BUSY], env=busy_env)
    try:
        time.sleep(1.0)  # let it import torch and start spinning
        busy, busy_cpu = _time_steps(step, steps, seconds)
    finally:
        neighbour.kill()
        neighbour.wait()
    return {"quiet_ms": quiet, "busy_ms": busy, "quiet_cpu_ms": quiet_cpu, "busy_cpu_ms": busy_cpu,
            "threads": threads, "precision": precision, "levels": levels,
            "loss": last[0]}


# -- parent: alternate the variants -----------------------------------------------------------------------

def run_variant(name: str, steps: int, seconds: float, batch: int, image: int) -> dict[str, Any]:
    variant = VARIANTS[name]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    if variant["passive"]:
        env["OMP_WAIT_POLICY"] = "PASSIVE"
    cmd = [sys.executable, __file__, "--child", name, "--steps", str(steps), "--seconds", str(seconds),
           "--batch", str(batch), "--size", str(image)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6, help="timed steps per condition, at most")
    parser.add_argument("--seconds", type=float, default=4.0, help="...or fewer (>= 2) past this many seconds")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--batch", type=int, default=32, help="pairs per step")
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, choices=list(VARIANTS))
    parser.add_argument("--child", choices=list(VARIANTS), help=argparse.SUPPRESS)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(VARIANTS[args.child], args.steps, args.seconds, args.batch, args.size)))
        return

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    results: dict[str, list[dict[str, Any]]] = {name: [] for name in args.variants}
    for k in range(args.rounds):
        for name in args.variants:
            r = run_variant(name, args.steps, args.seconds, args.batch, args.size)
            results[name].append(r)
            print(f"round {k}: {name:<9} quiet {r['quiet_ms']:7.1f} ms (CPU {r['quiet_cpu_ms']:7.1f})  busy "
                  f"{r['busy_ms']:7.1f} ms (CPU {r['busy_cpu_ms']:7.1f})  (load {os.getloadavg()[0]:.2f})", flush=True)
    keys = ("quiet_ms", "busy_ms", "quiet_cpu_ms", "busy_cpu_ms", "loss")
    med = {name: {key: statistics.median(r[key] for r in runs) for key in keys} for name, runs in results.items()}
    print(f"Stage 1 step, SplitNet baseline + 5 heads, {args.batch} pairs at {args.size}x{args.size}, "
          f"median of {args.rounds} round(s), 2-{args.steps} steps per condition (ms/step)")
    print(f"{'variant':<10} {'prec':>5} {'thr':>4} {'bl':>3} {'quiet':>8} {'busy':>8} {'cpu q':>8} {'cpu b':>8} "
          f"{'loss':>7}")
    for name, runs in results.items():
        r, m = runs[0], med[name]
        print(f"{name:<10} {r['precision']:>5} {r['threads']:>4} {r['levels']:>3} {m['quiet_ms']:>8.1f} "
              f"{m['busy_ms']:>8.1f} {m['quiet_cpu_ms']:>8.1f} {m['busy_cpu_ms']:>8.1f} {m['loss']:>7.3f}")
    if "today" in med and "new" in med:
        q = med["today"]["quiet_ms"] / med["new"]["quiet_ms"]
        b = med["today"]["busy_ms"] / med["new"]["busy_ms"]
        c = med["today"]["quiet_cpu_ms"] / med["new"]["quiet_cpu_ms"]
        print(f"today / new: quiet {q:.2f}x, next to a busy 2-thread process {b:.2f}x (target >= 2x in both); "
              f"CPU time per step, quiet {c:.2f}x")
    print(f"load avg {load_before[0]:.2f} -> {os.getloadavg()[0]:.2f}, cpus {os.cpu_count()}, "
          f"{time.perf_counter() - t0:.0f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"load_avg_1m_before_after": [load_before[0], os.getloadavg()[0]],
                                         "runs": results, "medians": med}, indent=2) + "\n")


if __name__ == "__main__":
    main()
