"""Search spaces S and L, the weight-sharing supernet, the standalone encoder and the architecture JSON.

Torch only. The binding contract is ``docs/interfaces.md`` (section ``autonav.search_space``):

>>> arch = baseline_architecture(in_channels=4, image_size=64)          # SplitNet, S:c7-c3-c3-c3
>>> supernet = build_supernet("S", in_channels=4, feature_dim=512, image_size=64)
>>> out = supernet(x, arch.indices)                                     # EncoderOutput(feature_map, feature)
>>> out = UniformPath(seed=0)(supernet, x)                              # SPOS, AN-Eq. 10 / AN-Eq. 13
>>> encoder = build_encoder(arch, 512, supernet=supernet)               # standalone, inherited weights
>>> ref = reference_architecture("resnet18", 4, 64)                      # R18:b3-b3-..., a fixed reference
"""

from autonav.search_space.architecture import (
    FORMAT_VERSION,
    REFERENCE_ARCHITECTURES,
    Architecture,
    architecture_from_dict,
    architecture_to_dict,
    baseline_architecture,
    load_architecture,
    reference_architecture,
    resnet18_architecture,
    save_architecture,
)
from autonav.search_space.complexity import Complexity, count_complexity
from autonav.search_space.encoder import Encoder, EncoderOutput, build_encoder
from autonav.search_space.ops import LayerSpec, OpInfo, build_op, get_op, list_ops, register_op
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
    TwoPath,
    UniformPath,
)
from autonav.search_space.supernet import MixedLayer, Supernet, build_supernet

__all__ = [
    "FORMAT_VERSION",
    "L_CANDIDATES",
    "R18_WIDTHS",
    "REFERENCE_ARCHITECTURES",
    "S_CANDIDATES",
    "Architecture",
    "Complexity",
    "Encoder",
    "EncoderOutput",
    "FixedPath",
    "FullMixture",
    "LayerSpec",
    "MixedLayer",
    "OpInfo",
    "PathChoice",
    "ProxylessBinaryGate",
    "SamplingStrategy",
    "SearchSpace",
    "Supernet",
    "TwoPath",
    "UniformPath",
    "architecture_from_dict",
    "architecture_to_dict",
    "baseline_architecture",
    "build_encoder",
    "build_op",
    "build_supernet",
    "count_architectures",
    "count_complexity",
    "define_reference_space",
    "define_space",
    "enumerate_architectures",
    "get_op",
    "get_space",
    "list_ops",
    "list_spaces",
    "load_architecture",
    "reference_architecture",
    "register_op",
    "resnet18_architecture",
    "sample_architectures",
    "save_architecture",
]
