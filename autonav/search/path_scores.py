"""Every path of a small space scored through a frozen supernet, sharing the work of common prefixes.

Scoring the 625 paths of S one by one (:func:`~autonav.search.bc_search.bc_validation_loss`) runs the first
layers 625 times over the same frames, though only 5 (then 25, then 125) distinct prefixes exist. Here the
supernet's layers are walked depth first over the prefix tree: each layer's output for the frames of D_V
is computed once per distinct prefix and handed to every path below it, and at each leaf the policy reads
the path's features (:func:`autonav.policy.nll.demonstration_nll`). The supernet is in eval mode, so every
frame is independent of the others and batching all of them changes nothing but float rounding.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from autonav.policy.bc import Demonstration
from autonav.policy.demos import DemoSet
from autonav.policy.nll import demonstration_nll
from autonav.policy.recurrent import RecurrentPolicy
from autonav.search_space.supernet import MixedLayer, Supernet

Arch = tuple[int, ...]


def _in_batches(fn: Callable[[Tensor], Tensor], x: Tensor, batch: int) -> Tensor:
    return torch.cat([fn(x[i:i + batch]) for i in range(0, len(x), batch)])


@torch.no_grad()
def score_every_path(supernet: Supernet, policy: RecurrentPolicy, demos: DemoSet, chunk_len: int, lanes: int,
                     feature_source: str = "projection", batch: int = 256,
                     skip: Callable[[Arch], bool] | None = None,
                     on_score: Callable[[Arch, float], None] | None = None) -> dict[Arch, float]:
    """D_V BC loss of every path of ``supernet`` (``skip(arch)`` True: already known, not scored), in index
    order; ``on_score(arch, loss)`` is called after each."""
    supernet.eval()
    frames = torch.from_numpy(np.concatenate([np.asarray(d.observation) for d in demos.demos])).float()
    x0 = frames.permute(0, 3, 1, 2).contiguous()
    cuts = np.cumsum([len(d) for d in demos.demos])[:-1]
    scores: dict[Arch, float] = {}

    def leaf(net: Supernet, x: Tensor, arch: Arch) -> None:
        flat = x.flatten(1)
        feature = _in_batches(net.projection, flat, batch) if feature_source == "projection" else flat
        parts = np.split(feature.numpy(), cuts)
        featured = DemoSet([Demonstration(observation=p, goal=d.goal, action=d.action, label=d.label)
                            for p, d in zip(parts, demos.demos)], demos.scenes)
        scores[arch] = demonstration_nll(policy, featured, chunk_len, lanes)[0]
        if on_score is not None:
            on_score(arch, scores[arch])

    def below(prefix: Arch, depth: int) -> bool:
        """True when every path under ``prefix`` is skipped (nothing to compute there)."""
        if skip is None:
            return False
        rest = supernet.num_choices[len(prefix):]
        return all(skip(prefix + tail) for tail in np.ndindex(*rest)) if rest else skip(prefix)

    def walk(net: Supernet, x: Tensor, layer: int, prefix: Arch, first: int | None) -> None:
        if layer == len(net.layers):
            leaf(net, x, prefix)
            return
        module = net.layers[layer]
        if not isinstance(module, MixedLayer):
            walk(net, _in_batches(module, x, batch), layer + 1, prefix, first)
            return
        for k, candidate in enumerate(module.candidates):
            if (first is not None and not prefix and k != first) or below(prefix + (k,), layer):
                continue
            walk(net, _in_batches(candidate, x, batch), layer + 1, prefix + (k,), first)

    subnets = getattr(supernet, "subnets", None)  # a few-shot supernet: sub-supernet k holds the paths k, ...
    if subnets is None:
        walk(supernet, x0, 0, (), None)
    else:
        for k, sub in enumerate(subnets):
            sub.eval()
            walk(sub, x0, 0, (), k)
    return dict(sorted(scores.items()))
