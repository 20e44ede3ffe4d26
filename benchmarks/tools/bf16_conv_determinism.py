"""Is the bf16 weight gradient of a conv on a map smaller than its padding deterministic on this CPU?

    python benchmarks/tools/bf16_conv_determinism.py [--calls 30] [--channels 128]

For each (kernel, input size) it computes the weight gradient of a ``channels``-channel conv ("same"
padding, batch 8, a fixed random input) ``--calls`` times under CPU bf16 autocast, with ``nn.Conv2d`` and
with :class:`autonav.search_space.blocks.SameConv2d`, and prints how many calls differ from the first and
how many gave a non-finite gradient. One torch thread. On the AMD EPYC of issue 14's note the plain conv's
gradient varied where the padding exceeds the map (5x5 on 1x1, 7x7 on 1x1 and 2x2), which SameConv2d runs
in fp32.
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from autonav.search_space.blocks import SameConv2d


def weight_gradients(conv: nn.Conv2d, x: torch.Tensor, calls: int) -> list[torch.Tensor]:
    grads = []
    for _ in range(calls):
        conv.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = conv(x)
        out.float().square().mean().backward()
        grads.append(conv.weight.grad.clone())
    return grads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=30)
    parser.add_argument("--channels", type=int, default=128)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"CPU capability {torch.backends.cpu.get_cpu_capability()}, torch {torch.__version__}, "
          f"{args.channels} channels, {args.calls} calls each")
    print("kernel  map    nn.Conv2d differing / non-finite    SameConv2d differing / non-finite")
    for kernel in (3, 5, 7):
        for size in (1, 2, 3, 4):
            torch.manual_seed(0)
            plain = nn.Conv2d(args.channels, args.channels, kernel, padding=kernel // 2)
            same = SameConv2d(args.channels, args.channels, kernel, padding=kernel // 2)
            same.load_state_dict(plain.state_dict())
            x = torch.randn(8, args.channels, size, size)
            cells = []
            for conv in (plain, same):
                grads = weight_gradients(conv, x, args.calls)
                differing = sum(not torch.equal(g, grads[0]) for g in grads[1:])
                nonfinite = sum(not bool(torch.isfinite(g).all()) for g in grads)
                cells.append(f"{differing:>3} of {args.calls - 1} / {nonfinite}")
            print(f"{kernel}x{kernel}     {size}x{size}    {cells[0]:<32}    {cells[1]}")


if __name__ == "__main__":
    main()
