"""The weight-sharing supernet: a list of candidate lists over the skeleton (SinglePathOneShot style).

Each searchable slot is a :class:`MixedLayer` holding one module per candidate; fixed slots (S's pools)
are plain modules. ``forward(x, arch)`` runs one explicit path (length- and range-checked);
``forward_paths(x, paths)`` runs whatever a :mod:`~autonav.search_space.strategies` object chose;
``extract(arch)`` gives the standalone encoder of one path with its weights (weight inheritance).
The architecture logits β (one vector per searchable layer, Sec. 3.3) are a separate parameter group,
so the two stages of Algorithm 1 can freeze one group and optimise the other.

Candidates that are not on a path are not executed, so their parameters get no gradient at all
(``grad is None`` after ``zero_grad(set_to_none=True)``, torch's default) and torch optimisers skip them:
no momentum, Adam moment or weight-decay drift on unsampled ops (STYLE.md item 9).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from autonav.errors import ArchitectureError
from autonav.search_space.architecture import Architecture, check_channels, check_feature_dim, image_size_pair
from autonav.search_space.blocks import output_shape
from autonav.search_space.encoder import Encoder, EncoderOutput, check_input
from autonav.search_space.ops import LayerSpec, build_op
from autonav.search_space.spaces import SearchSpace, check_indices, count_architectures, get_space
from autonav.search_space.strategies import PathChoice


class MixedLayer(nn.Module):
    """One searchable layer: every candidate op built for the same :class:`LayerSpec`.

    Several weighted paths (AN-Eq. 11) are summed as ``m = g_r + Σ_{k≠r} w_k (g_k - g_r)`` with ``r`` the last
    path, which equals ``Σ_k w_k g_k`` because the weights sum to one (softmax). Autograd then keeps the
    ``n - 1`` differences and ``m`` for backward instead of the ``n`` outputs and ``m``, so two paths
    hold two ops' worth of activations, not two and a half; ``∂L/∂β`` is unchanged because
    ``Σ_k ∂w_k/∂β = 0``. Weights that do not sum to one (``PathChoice.normalized=False``) use the plain sum.
    """

    def __init__(self, op_names: Sequence[str], spec: LayerSpec) -> None:
        super().__init__()
        self.op_names = tuple(op_names)
        self.spec = spec
        self.candidates = nn.ModuleList(build_op(name, spec) for name in self.op_names)

    def forward(self, x: Tensor, choice: PathChoice) -> Tensor:
        """Run the chosen candidates; several are summed with their weights (AN-Eq. 11)."""
        if choice.weights is None:
            return self.candidates[choice.indices[0]](x)
        weights = choice.weights
        if not choice.normalized:
            out = self.candidates[choice.indices[0]](x) * weights[0]
            for k, index in enumerate(choice.indices[1:], start=1):
                out = out.addcmul_(self.candidates[index](x), weights[k])  # in place: the sum is never saved
            return out
        ref = self.candidates[choice.indices[-1]](x)
        if len(choice.indices) == 1:
            return ref * weights[0]
        out = None
        for k, index in enumerate(choice.indices[:-1]):
            diff = self.candidates[index](x) - ref
            out = torch.addcmul(ref, diff, weights[k]) if out is None else out.addcmul_(diff, weights[k])
        assert out is not None
        return out


class Supernet(nn.Module):
    """All architectures of ``space`` with shared weights, a shared projection head, and logits β."""

    def __init__(
        self, space: str | SearchSpace, in_channels: int, feature_dim: int, image_size: int | tuple[int, int] = 64
    ) -> None:
        super().__init__()
        self.space = get_space(space)
        if count_architectures(self.space) < 2:
            raise ArchitectureError(
                f"space: {self.space.name} holds a single architecture, there is nothing to search (use S or L)"
            )
        self.in_channels = check_channels(in_channels)
        self.feature_dim = check_feature_dim(feature_dim)
        self.image_size = image_size_pair(image_size)
        layers: list[nn.Module] = []
        for slot, spec in zip(self.space.slots, self.space.layer_specs(in_channels)):
            layers.append(
                MixedLayer(slot.candidates, spec) if slot.in_architecture else build_op(slot.candidates[0], spec)
            )
        self.layers = nn.ModuleList(layers)
        # β: zeros = uniform softmax at the start of the search.
        self.arch_logits = nn.ParameterList(nn.Parameter(torch.zeros(n)) for n in self.space.num_choices)
        first_path = nn.Sequential(*self.modules_for([0] * self.space.num_layers))
        self.feature_map_shape = output_shape(first_path, in_channels, self.image_size)
        c, h, w = self.feature_map_shape
        self.projection = nn.Linear(c * h * w, feature_dim)

    # -- parameter groups ------------------------------------------------------------------------------
    @property
    def num_choices(self) -> list[int]:
        return self.space.num_choices

    def arch_parameters(self) -> list[nn.Parameter]:
        """β, one logit vector per searchable layer (optimised by AN-Eq. 12)."""
        return list(self.arch_logits)

    def weight_parameters(self) -> list[nn.Parameter]:
        """Every parameter except β: the shared op weights ω_f and the projection."""
        arch = {id(p) for p in self.arch_logits}
        return [p for p in self.parameters() if id(p) not in arch]

    def set_arch_trainable(self, trainable: bool) -> None:
        for p in self.arch_parameters():
            p.requires_grad_(trainable)

    def set_weights_trainable(self, trainable: bool) -> None:
        for p in self.weight_parameters():
            p.requires_grad_(trainable)

    def arch_probabilities(self) -> list[Tensor]:
        """softmax(β) per layer (the weights of AN-Eq. 11)."""
        return [torch.softmax(b.detach(), dim=0) for b in self.arch_logits]

    # -- forward ---------------------------------------------------------------------------------------
    def modules_for(self, arch: Sequence[int]) -> list[nn.Module]:
        """The module of every slot on path ``arch`` (fixed slots included), for weight inheritance."""
        chosen = iter(check_indices(self.space, arch))
        return [layer.candidates[next(chosen)] if isinstance(layer, MixedLayer) else layer for layer in self.layers]

    def forward(self, x: Tensor, arch: Sequence[int]) -> EncoderOutput:
        """Single path ``arch`` (one op index per searchable layer)."""
        return self.forward_paths(x, [PathChoice((i,)) for i in check_indices(self.space, arch)])

    def forward_paths(self, x: Tensor, paths: Sequence[PathChoice]) -> EncoderOutput:
        """Run the paths a strategy chose (one PathChoice per searchable layer)."""
        if len(paths) != self.space.num_layers:
            raise ValueError(f"space {self.space.name} needs {self.space.num_layers} path choices, got {len(paths)}")
        check_input(x, self.in_channels, self.image_size)
        choices: Iterator[PathChoice] = iter(paths)
        for layer in self.layers:
            x = layer(x, next(choices)) if isinstance(layer, MixedLayer) else layer(x)
        return EncoderOutput(x, self.projection(x.flatten(1)))

    # -- deriving the result ---------------------------------------------------------------------------
    def derive(self) -> tuple[int, ...]:
        """AN-Eq. 14: the op with the largest β in every layer."""
        return tuple(int(torch.argmax(b.detach()).item()) for b in self.arch_logits)

    def architecture(
        self, arch: Sequence[int] | None = None, provenance: Mapping[str, Any] | None = None
    ) -> Architecture:
        """An :class:`Architecture` for path ``arch`` (default: AN-Eq. 14), carrying the current β."""
        indices = self.derive() if arch is None else check_indices(self.space, arch)
        return Architecture(
            space=self.space.name,
            ops=self.space.ops_of(indices),
            in_channels=self.in_channels,
            image_size=self.image_size,
            beta=tuple(tuple(float(v) for v in b.detach().cpu()) for b in self.arch_logits),
            provenance=dict(provenance or {}),
        )


    def extract(self, arch: Architecture) -> Encoder:
        """Standalone encoder for ``arch`` with the weights of its chosen ops copied from here (inheritance).

        It computes exactly what ``self(x, arch.indices)`` computes (up to the summation order of its
        channels-last kernels), so a searched architecture is evaluated or fine-tuned without the supernet.
        """
        mismatch = [
            (name, mine, theirs)
            for name, mine, theirs in (
                ("space", arch.space, self.space.name),
                ("in_channels", arch.in_channels, self.in_channels),
                ("image_size", arch.image_size, self.image_size),
            )
            if mine != theirs
        ]
        if mismatch:
            name, mine, theirs = mismatch[0]
            raise ArchitectureError(f"{name}: architecture has {mine!r} but the supernet has {theirs!r}")
        encoder = Encoder(arch.space, arch.ops, arch.in_channels, arch.image_size, self.feature_dim)
        for target, source in zip(encoder.features, self.modules_for(arch.indices)):
            target.load_state_dict(source.state_dict())
        encoder.projection.load_state_dict(self.projection.state_dict())
        return encoder


# -- the few-shot supernet (Zhao et al., ICML 2021) ---------------------------------------------
# A few-shot supernet (Zhao et al., ICML 2021): one sub-supernet per candidate of the first searchable layer.
#
# Weight sharing couples every path through the same op weights, and that coupling is one reason a one-shot
# supernet ranks architectures poorly. Splitting the supernet on one layer's choice removes the coupling
# between paths that differ there: sub-supernet k holds the paths whose first layer is candidate k, and only
# those paths ever train it. Zhao et al. found that splitting on a single layer already helped every one-shot
# method they tried on NAS-Bench-201; the cost is K times the weights (for S, 5 supernets of a few MB each).
#
# :class:`FewShotSupernet` presents the :class:`~autonav.search_space.supernet.Supernet` interface the stages
# use (single-path ``forward`` / ``forward_paths``, ``extract``, the parameter groups), routing each call to the
# sub-supernet of its path. The decoders of Stage 1 stay shared. Paths that *mix* candidates at the split
# layer (the two-path β update, AN-Eq. 11) have no sub-supernet, so a few-shot search derives α* by scoring
# single paths (``search.derive: exhaustive`` or ``evolution``).

SPLIT_LAYER = 0
"""The searchable layer whose choice picks the sub-supernet (the first, as the issue asks)."""


class FewShotSupernet(nn.Module):
    """K sub-supernets, one per candidate of layer :data:`SPLIT_LAYER`; one β shared by all (unused in Stage 1)."""

    def __init__(self, space: str, in_channels: int, feature_dim: int, image_size: int | tuple[int, int] = 64) -> None:
        super().__init__()
        first = Supernet(space, in_channels, feature_dim, image_size)
        self.subnets = nn.ModuleList(
            [first] + [Supernet(space, in_channels, feature_dim, image_size)
                       for _ in range(first.space.num_choices[SPLIT_LAYER] - 1)])
        self.space, self.in_channels, self.feature_dim = first.space, first.in_channels, first.feature_dim
        self.image_size, self.feature_map_shape = first.image_size, first.feature_map_shape
        self.arch_logits = nn.ParameterList(nn.Parameter(torch.zeros(n)) for n in self.space.num_choices)
        for sub in self.subnets:  # one β, the wrapper's: the subnets' own logits never train and are not saved
            del sub.arch_logits
            sub.arch_logits = self.arch_logits  # type: ignore[assignment]

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:  # type: ignore[override]
        out = super().state_dict(*args, **kwargs)
        return {k: v for k, v in out.items() if not (k.startswith("subnets.") and ".arch_logits." in k)}

    def load_state_dict(self, state: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        full = dict(state)
        for k, sub in enumerate(self.subnets):
            for i in range(len(self.arch_logits)):
                full.setdefault(f"subnets.{k}.arch_logits.{i}", state.get(f"arch_logits.{i}", sub.arch_logits[i]))
        return super().load_state_dict(full, strict=strict, assign=assign)

    @property
    def num_choices(self) -> list[int]:
        return self.space.num_choices

    @property
    def projection(self) -> nn.Linear:
        """The first sub-supernet's projection (every sub-supernet's has the same shape)."""
        return self.subnets[0].projection

    def sub_for(self, arch: Sequence[int]) -> Supernet:
        """The sub-supernet that holds path ``arch``."""
        return self.subnets[check_indices(self.space, arch)[SPLIT_LAYER]]

    # -- parameter groups and AN-Eq. 14, Supernet's own: they read only ``arch_logits`` and ``parameters()`` ---
    arch_parameters = Supernet.arch_parameters
    weight_parameters = Supernet.weight_parameters
    set_arch_trainable = Supernet.set_arch_trainable
    set_weights_trainable = Supernet.set_weights_trainable
    arch_probabilities = Supernet.arch_probabilities
    derive = Supernet.derive

    # -- forward ------------------------------------------------------------------------------------------
    def forward(self, x: Tensor, arch: Sequence[int]) -> EncoderOutput:
        return self.sub_for(arch)(x, arch)

    def forward_paths(self, x: Tensor, paths: Sequence[PathChoice]) -> EncoderOutput:
        """Single path at the split layer (any choice elsewhere), routed to that path's sub-supernet."""
        split = paths[SPLIT_LAYER]
        if len(split.indices) != 1:
            raise ArchitectureError("a few-shot supernet runs one candidate at its split layer; two-path β updates "
                                    "need encoder.few_shot: false")
        return self.subnets[split.indices[0]].forward_paths(x, paths)

    def modules_for(self, arch: Sequence[int]) -> list[nn.Module]:
        return self.sub_for(arch).modules_for(arch)

    # -- the result -----------------------------------------------------------------------------------------
    def architecture(self, arch: Sequence[int] | None = None,
                     provenance: Mapping[str, Any] | None = None) -> Architecture:
        indices = self.derive() if arch is None else check_indices(self.space, arch)
        return self.subnets[indices[SPLIT_LAYER]].architecture(indices, provenance)

    def extract(self, arch: Architecture) -> Encoder:
        return self.sub_for(arch.indices).extract(arch)


def build_supernet(
    space: str, in_channels: int, feature_dim: int, image_size: int | tuple[int, int] = 64, few_shot: bool = False
) -> Supernet:
    """The supernet of ``space`` for ``in_channels``-channel images of ``image_size`` (int or (h, w)); with
    ``few_shot`` one sub-supernet per candidate of the first layer (:class:`FewShotSupernet`)."""
    if few_shot:
        return FewShotSupernet(space, in_channels, feature_dim, image_size)  # type: ignore[return-value]
    return Supernet(space, in_channels, feature_dim, image_size)
