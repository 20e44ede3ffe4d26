"""Search spaces S and L, the weight-sharing supernet, the standalone encoder and the architecture JSON.

The binding contract is ``docs/interfaces.md`` (section ``autonav.search_space``):

>>> arch = baseline_architecture(in_channels=4, image_size=64)          # SplitNet, S:c7-c3-c3-c3
>>> supernet = build_supernet("S", in_channels=4, feature_dim=512, image_size=64)
>>> out = supernet(x, arch.indices)                                     # EncoderOutput(feature_map, feature)
>>> out = UniformPath(seed=0)(supernet, x)                              # SPOS, AN-Eq. 10 / AN-Eq. 13
>>> encoder = supernet.extract(arch)                                    # standalone, inherited weights
>>> encoder = build_encoder(arch, 512)                                  # standalone, fresh weights
>>> ref = reference_architecture("resnet18", 4, 64)                      # R18:b3-b3-..., a fixed reference

Modules, lowest first; each imports only modules listed before it (``tests/test_search_space_layers.py``):

* ``layer_spec`` -- the shape contract of one layer; ``config`` -- the ``encoder:`` section of an experiment
  (:class:`~autonav.search_space.config.EncoderConfig`, no torch); ``blocks``, ``complexity`` -- the torch building blocks
  of the ops and the params / MACs counter;
* ``ops``, ``spaces`` -- the op registry (timm style; the built-in factories import ``blocks`` when called)
  and the spaces, no torch at import;
* ``architecture`` -- the :class:`Architecture` value and the field validators, no torch;
* ``encoder`` -- the standalone :class:`Encoder` (``build_encoder``);
* ``strategies`` -- how a forward picks its paths, against the :class:`SupernetLike` protocol;
* ``supernet`` -- the weight-sharing :class:`Supernet` (``Supernet.extract(arch) -> Encoder``);
* ``record`` -- the architecture JSON file, with params / MACs measured on the built encoder.

Names are imported on first use, so ``import autonav.search_space.architecture`` loads no torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.utils.lazy import lazy_getattr

_EXPORTS = {
    "LayerSpec": "autonav.search_space.layer_spec",
    "OpInfo": "autonav.search_space.ops",
    "build_op": "autonav.search_space.ops",
    "get_op": "autonav.search_space.ops",
    "list_ops": "autonav.search_space.ops",
    "register_op": "autonav.search_space.ops",
    "L_CANDIDATES": "autonav.search_space.spaces",
    "R18_WIDTHS": "autonav.search_space.spaces",
    "S_CANDIDATES": "autonav.search_space.spaces",
    "SearchSpace": "autonav.search_space.spaces",
    "count_architectures": "autonav.search_space.spaces",
    "define_reference_space": "autonav.search_space.spaces",
    "define_space": "autonav.search_space.spaces",
    "enumerate_architectures": "autonav.search_space.spaces",
    "get_space": "autonav.search_space.spaces",
    "list_spaces": "autonav.search_space.spaces",
    "sample_architectures": "autonav.search_space.spaces",
    "Complexity": "autonav.search_space.complexity",
    "count_complexity": "autonav.search_space.complexity",
    "REFERENCE_ARCHITECTURES": "autonav.search_space.architecture",
    "Architecture": "autonav.search_space.architecture",
    "baseline_architecture": "autonav.search_space.architecture",
    "reference_architecture": "autonav.search_space.architecture",
    "resnet18_architecture": "autonav.search_space.architecture",
    "Encoder": "autonav.search_space.encoder",
    "EncoderOutput": "autonav.search_space.encoder",
    "build_encoder": "autonav.search_space.encoder",
    "FixedPath": "autonav.search_space.strategies",
    "FullMixture": "autonav.search_space.strategies",
    "PathChoice": "autonav.search_space.strategies",
    "ProxylessBinaryGate": "autonav.search_space.strategies",
    "SamplingStrategy": "autonav.search_space.strategies",
    "SupernetLike": "autonav.search_space.strategies",
    "TwoPath": "autonav.search_space.strategies",
    "UniformPath": "autonav.search_space.strategies",
    "MixedLayer": "autonav.search_space.supernet",
    "Supernet": "autonav.search_space.supernet",
    "build_supernet": "autonav.search_space.supernet",
    "FORMAT_VERSION": "autonav.search_space.record",
    "architecture_from_dict": "autonav.search_space.record",
    "architecture_to_dict": "autonav.search_space.record",
    "load_architecture": "autonav.search_space.record",
    "save_architecture": "autonav.search_space.record",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from autonav.search_space.architecture import (
        REFERENCE_ARCHITECTURES,
        Architecture,
        baseline_architecture,
        reference_architecture,
        resnet18_architecture,
    )
    from autonav.search_space.complexity import Complexity, count_complexity
    from autonav.search_space.encoder import Encoder, EncoderOutput, build_encoder
    from autonav.search_space.layer_spec import LayerSpec
    from autonav.search_space.ops import OpInfo, build_op, get_op, list_ops, register_op
    from autonav.search_space.record import (
        FORMAT_VERSION,
        architecture_from_dict,
        architecture_to_dict,
        load_architecture,
        save_architecture,
    )
    from autonav.search_space.spaces import (
        L_CANDIDATES,
        R18_WIDTHS,
        S_CANDIDATES,
        SearchSpace,
        count_architectures,
        define_reference_space,
        define_space,
        enumerate_architectures,
        get_space,
        list_spaces,
        sample_architectures,
    )
    from autonav.search_space.strategies import (
        FixedPath,
        FullMixture,
        PathChoice,
        ProxylessBinaryGate,
        SamplingStrategy,
        SupernetLike,
        TwoPath,
        UniformPath,
    )
    from autonav.search_space.supernet import MixedLayer, Supernet, build_supernet


__getattr__ = lazy_getattr(__name__, _EXPORTS)
