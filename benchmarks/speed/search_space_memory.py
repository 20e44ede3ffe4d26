"""Memory and time of one forward+backward step: standalone vs single-path vs two-path vs full mixture.

The paper's claim (Sec. 3.3): sampling two paths per layer cuts the memory of differentiable search from N
paths (DARTS) to 2 and costs about one ordinary network. Goals checked here: two-path ÷ single-path ≤ 2.0
and full-mixture ÷ two-path ≥ N / 2.5 (3.6 for L, N = 9).

How memory is measured (CPU; torch has no CPU peak-allocation counter):

1. ``peak``: ``torch.profiler`` with ``profile_memory=True`` records every allocation and free of torch's
   CPU allocator and attributes it to the op that was running. Ordering the ops' *self* memory deltas by
   start time and taking the maximum of the running sum gives the peak number of bytes allocated during
   the step above what was live before it (the inputs and the weights are allocated beforehand and not
   counted; activations, parameter gradients and temporaries are). Memory allocated and freed inside a
   single op nets out, so short-lived temporaries inside one kernel are not seen: a slight under-estimate,
   the same for every mode.
2. ``saved``: ``torch.autograd.graph.saved_tensors_hooks`` sees every tensor autograd keeps for backward;
   summing the sizes of the distinct storages (parameters excluded) gives the activation memory held at
   the end of the forward pass, which is the quantity that scales with the number of paths. It
   cross-checks (1) and does not depend on allocator bookkeeping.

On a GPU (``--device cuda``) the script also reports ``torch.cuda.max_memory_allocated`` per step.
Single-path, two-path and standalone numbers average over ``--draws`` seeded two-path draws; the single
paths (and standalone nets) are exactly the two drawn paths, so the ratio compares like with like.

    python benchmarks/speed/search_space_memory.py                 # batch 32, 64×64 RGB-D, spaces S and L
    python benchmarks/speed/search_space_memory.py --regime search # weights frozen, only β trains (Alg. 1)
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.profiler import ProfilerActivity, profile

from autonav.search_space import (
    Architecture,
    EncoderOutput,
    FixedPath,
    FullMixture,
    Supernet,
    TwoPath,
    build_supernet,
)

MiB = 2**20


@dataclass
class Measurement:
    peak_bytes: float
    saved_bytes: float
    cuda_peak_bytes: float | None
    seconds: float


def profiled_peak(step: Callable[[], None]) -> int:
    """Peak bytes allocated during ``step`` above the level before it (method 1 in the module docstring)."""
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        step()
    events = sorted((e for e in prof.events() if e.self_cpu_memory_usage != 0), key=lambda e: e.time_range.start)
    live = peak = 0
    for event in events:
        live += event.self_cpu_memory_usage
        peak = max(peak, live)
    return peak


def saved_activation_bytes(forward: Callable[[], Tensor], params: list[nn.Parameter]) -> tuple[Tensor, int]:
    """Run ``forward`` and sum the distinct storages autograd saves for backward (method 2)."""
    param_ptrs = {p.untyped_storage().data_ptr() for p in params}
    storages: dict[int, int] = {}

    def pack(t: Tensor) -> Tensor:
        storage = t.untyped_storage()
        if storage.data_ptr() not in param_ptrs:
            storages[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        loss = forward()
    return loss, sum(storages.values())


def measure(model: nn.Module, run: Callable[[], EncoderOutput], device: torch.device, repeats: int) -> Measurement:
    """Peak / saved memory of one step, then the median time of ``repeats`` unprofiled steps."""
    params = list(model.parameters())

    def loss() -> Tensor:
        out = run()
        return out.feature.pow(2).mean()

    def step() -> None:
        model.zero_grad(set_to_none=True)
        loss().backward()

    step()  # warm-up (allocator, kernels)
    model.zero_grad(set_to_none=True)
    peak = profiled_peak(step)
    model.zero_grad(set_to_none=True)
    value, saved = saved_activation_bytes(loss, params)
    value.backward()
    cuda_peak = None
    if device.type == "cuda":
        model.zero_grad(set_to_none=True)
        torch.cuda.synchronize()
        base = torch.cuda.memory_allocated()
        torch.cuda.reset_peak_memory_stats()
        step()
        torch.cuda.synchronize()
        cuda_peak = float(torch.cuda.max_memory_allocated() - base)
    times = []
    for _ in range(repeats):
        model.zero_grad(set_to_none=True)
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    model.zero_grad(set_to_none=True)
    return Measurement(float(peak), float(saved), cuda_peak, statistics.median(times))


def average(items: list[Measurement]) -> Measurement:
    cuda = [m.cuda_peak_bytes for m in items if m.cuda_peak_bytes is not None]
    return Measurement(
        statistics.mean(m.peak_bytes for m in items),
        statistics.mean(m.saved_bytes for m in items),
        statistics.mean(cuda) if cuda else None,
        statistics.median(m.seconds for m in items),
    )


def bench_space(space: str, args: argparse.Namespace, device: torch.device) -> dict[str, Measurement]:
    """All four modes for one space at the same batch.

    Paired draws: each two-path draw (ops a_l, b_l per layer) is compared with the single paths
    a = (a_l) and b = (b_l) and their standalone networks, so the ratio is not noise from drawing
    cheap ops in one mode and expensive ones in the other.
    """
    torch.manual_seed(args.seed)
    net: Supernet = build_supernet(space, args.in_channels, args.feature_dim, args.image_size).to(device)
    x = torch.randn(args.batch, args.in_channels, args.image_size, args.image_size, device=device)
    search = args.regime == "search"
    net.set_weights_trainable(not search)
    x.requires_grad_(search)  # frozen weights: single paths still backpropagate (to the input)
    results: dict[str, list[Measurement]] = {"standalone": [], "single-path": [], "two-path": []}
    for i in range(args.draws):
        seed = args.seed + i
        paths = TwoPath(seed=seed).sample(net)
        for arch in (tuple(c.indices[0] for c in paths), tuple(c.indices[1] for c in paths)):
            encoder = net.extract(Architecture.from_indices(space, arch, args.in_channels, args.image_size)).to(device)
            encoder.requires_grad_(not search)
            results["standalone"].append(measure(encoder, lambda: encoder(x), device, args.repeats))
            fixed = FixedPath(arch)
            results["single-path"].append(measure(net, lambda: fixed(net, x), device, args.repeats))
        # A fresh TwoPath with the same seed replays the same draw in every step of the measurement.
        results["two-path"].append(measure(net, lambda: TwoPath(seed=seed)(net, x), device, args.repeats))
    mixture = FullMixture()
    out = {name: average(items) for name, items in results.items()}
    out["full-mixture"] = measure(net, lambda: mixture(net, x), device, args.repeats)
    return out


def print_table(space: str, n: int, rows: dict[str, Measurement], regime: str) -> dict[str, float]:
    cuda = rows["single-path"].cuda_peak_bytes is not None
    head = f"{'mode':<13} {'peak MiB':>9} {'saved MiB':>10}" + (f" {'cuda MiB':>9}" if cuda else "") + f" {'s/step':>8}"
    print(f"\nspace {space} (N = {n} candidates per layer), regime: {regime}")
    print(head)
    print("-" * len(head))
    for name, m in rows.items():
        line = f"{name:<13} {m.peak_bytes / MiB:>9.1f} {m.saved_bytes / MiB:>10.1f}"
        if cuda:
            line += f" {m.cuda_peak_bytes / MiB:>9.1f}"
        print(line + f" {m.seconds:>8.3f}")
    ratios = {
        "two/single (peak)": rows["two-path"].peak_bytes / rows["single-path"].peak_bytes,
        "two/single (saved)": rows["two-path"].saved_bytes / rows["single-path"].saved_bytes,
        "mixture/two (peak)": rows["full-mixture"].peak_bytes / rows["two-path"].peak_bytes,
        "mixture/two (saved)": rows["full-mixture"].saved_bytes / rows["two-path"].saved_bytes,
        "single/standalone (peak)": rows["single-path"].peak_bytes / rows["standalone"].peak_bytes,
        "two/single (time)": rows["two-path"].seconds / rows["single-path"].seconds,
        "mixture/two (time)": rows["full-mixture"].seconds / rows["two-path"].seconds,
    }
    for key, value in ratios.items():
        print(f"  {key:<26} {value:7.3f}")
    two_ok = ratios["two/single (peak)"] <= 2.0
    mix_ok = ratios["mixture/two (peak)"] >= n / 2.5
    print(f"  goal two/single <= 2.0: {'met' if two_ok else 'MISSED'};  "
          f"goal mixture/two >= N/2.5 = {n / 2.5:.1f}: {'met' if mix_ok else 'MISSED'}")
    return ratios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--in-channels", type=int, default=4, help="4 = RGB-D")
    parser.add_argument("--feature-dim", type=int, default=512)
    parser.add_argument("--spaces", nargs="+", default=["S", "L"])
    parser.add_argument("--draws", type=int, default=3, help="seeded architecture / two-path draws to average")
    parser.add_argument("--repeats", type=int, default=3, help="timed steps per measurement (median)")
    parser.add_argument("--regime", choices=["train", "search"], default="train",
                        help="train: weights and β get gradients; search: weights frozen (Algorithm 1)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    print(f"batch {args.batch}, {args.in_channels}x{args.image_size}x{args.image_size}, feature_dim "
          f"{args.feature_dim}, device {device}, threads {torch.get_num_threads()}, torch {torch.__version__}")
    for space in args.spaces:
        rows = bench_space(space, args, device)
        print_table(space, build_supernet(space, args.in_channels, 1, args.image_size).num_choices[0], rows,
                    args.regime)


if __name__ == "__main__":
    main()
