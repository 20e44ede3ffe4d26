"""Parameter, MAC and FLOP counts, measured with torch's own counter.

``torch.utils.flop_counter.FlopCounterMode`` counts conv / matmul FLOPs as 2 × multiply-accumulates and
ignores bias, normalisation, activation and pooling. We report

* ``flops``  — exactly what FlopCounterMode reports;
* ``macs``   — ``flops // 2``, the multiply-accumulates;
* ``bias_adds`` — one add per output element of every conv / linear that has a bias;
* ``macs_with_bias`` — ``macs + bias_adds``: the convention of ``thop`` (which the NAS literature and
  the paper's tables use: it counts ``in/groups * k*k + 1`` per conv output when a bias is present).

Why this matters for Table 1: SplitNet's encoder at 256×256 RGB has 208,011,264 MACs by torch's count
(416,022,528 FLOPs) and 557,056 bias adds, together 208,568,320 = the paper's "208.57M FLOPs". No choice
of padding reproduces the figure without the bias adds (padding 0 or 1 on the 7×7 stem or 0 on the 3×3s
gives 166–196M); "same" padding (3 or 2 on the stem, 1 on the 3×3s) with ``bias=True`` does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode


@dataclass(frozen=True)
class Complexity:
    """Counts for one module at one input size (batch 1)."""

    params: int
    macs: int
    flops: int
    bias_adds: int

    @property
    def macs_with_bias(self) -> int:
        """MACs as the paper (thop) counts them: multiply-accumulates plus bias adds."""
        return self.macs + self.bias_adds

    def __add__(self, other: Complexity) -> Complexity:
        return Complexity(
            self.params + other.params,
            self.macs + other.macs,
            self.flops + other.flops,
            self.bias_adds + other.bias_adds,
        )

    def to_dict(self) -> dict[str, int]:
        return {**asdict(self), "macs_with_bias": self.macs_with_bias}

    def summary(self) -> str:
        """One line with millions, e.g. ``params 0.25M, MACs 208.01M (+bias 208.57M), FLOPs 416.02M``."""
        return (
            f"params {self.params / 1e6:.2f}M, MACs {self.macs / 1e6:.2f}M "
            f"(with bias adds {self.macs_with_bias / 1e6:.2f}M), FLOPs {self.flops / 1e6:.2f}M"
        )


def count_complexity(module: nn.Module, input_shape: tuple[int, ...]) -> Complexity:
    """Run ``module`` once on zeros of shape ``(1, *input_shape)`` under FlopCounterMode and count."""
    bias_adds = 0

    def hook(mod: nn.Module, _inputs: object, output: torch.Tensor) -> None:
        nonlocal bias_adds
        if isinstance(mod, (nn.Conv2d, nn.Linear)) and mod.bias is not None:
            bias_adds += output.numel()

    handles = [m.register_forward_hook(hook) for m in module.modules()]
    was_training = module.training
    module.eval()
    try:
        param = next(module.parameters(), None)
        device = param.device if param is not None else torch.device("cpu")
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            module(torch.zeros(1, *input_shape, device=device))
    finally:
        module.train(was_training)
        for handle in handles:
            handle.remove()
    flops = int(counter.get_total_flops())
    params = sum(p.numel() for p in module.parameters())
    return Complexity(params=params, macs=flops // 2, flops=flops, bias_adds=bias_adds)
