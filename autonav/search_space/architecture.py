"""An architecture of a search space, its one-line string form, and its JSON file.

The JSON file is what the search writes and what ``autonav export`` writes and checks: plain data only
(``json.loads``; loading never executes code), with a format version, the space, one op name per
searchable layer, input channels and size, params / MACs / FLOPs at that size, optionally β and
softmax(β) per layer, and provenance. :func:`load_architecture` validates every field and raises
:class:`~autonav.errors.ArchitectureError` with a one-line message naming the field.

The compact string (timm / AutoDL style) is ``<space>:<op>-<op>-...`` with each op's short code, e.g.
SplitNet's baseline ``S:c7-c3-c3-c3``; :meth:`Architecture.from_string` also accepts full op names.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from autonav import __version__
from autonav.errors import ArchitectureError
from autonav.search_space.encoder import Encoder, check_channels, check_feature_dim, image_size_pair
from autonav.search_space.ops import get_op, output_shape
from autonav.search_space.spaces import R18, get_space
from autonav.utils.files import atomic_write_json

FORMAT_NAME = "autonav-architecture"
FORMAT_VERSION = 1

BASELINE_OPS: tuple[str, ...] = ("conv7x7", "conv3x3", "conv3x3", "conv3x3")
"""SplitNet's shallow encoder as a member of space S (the pools are S's fixed 2×2 max pools)."""

PAPER_IMAGE_SIZE = 256

DOCUMENT_FIELDS: tuple[str, ...] = (
    "format", "format_version", "arch_string", "space", "ops", "in_channels", "image_size", "params", "macs",
    "flops", "complexity", "layers", "beta", "provenance",
)
"""Top-level fields of an architecture file (:func:`architecture_to_dict`); any other is refused."""


@dataclass(frozen=True)
class Architecture:
    """One architecture: space name, op name per searchable layer, input channels and size (h, w).

    ``beta`` holds the search's logits per layer when there are any; ``provenance`` free-form plain data
    (config, seed, git commit). Constructing one validates it, so an invalid Architecture never exists.
    """

    space: str
    ops: tuple[str, ...]
    in_channels: int
    image_size: tuple[int, int]
    beta: tuple[tuple[float, ...], ...] | None = None
    provenance: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        space = get_space(self.space)
        if isinstance(self.ops, str) or not isinstance(self.ops, Sequence):
            raise ArchitectureError(f"ops: expected a list of op names, got {self.ops!r}")
        if not all(isinstance(op, str) for op in self.ops):
            raise ArchitectureError(f"ops: expected op names (strings), got {list(self.ops)!r}")
        space.indices_of(self.ops)
        object.__setattr__(self, "ops", tuple(get_op(op).name for op in self.ops))
        object.__setattr__(self, "in_channels", check_channels(self.in_channels))
        object.__setattr__(self, "image_size", image_size_pair(self.image_size))
        if self.beta is not None:
            object.__setattr__(self, "beta", _check_beta(self.beta, space.num_choices))

    @property
    def indices(self) -> tuple[int, ...]:
        """Op index per searchable layer (what ``Supernet.forward`` takes)."""
        return get_space(self.space).indices_of(self.ops)

    @classmethod
    def from_indices(
        cls, space: str, indices: Sequence[int], in_channels: int, image_size: int | tuple[int, int]
    ) -> Architecture:
        return cls(space, get_space(space).ops_of(indices), in_channels, image_size)  # type: ignore[arg-type]

    def to_string(self) -> str:
        """Compact one-line form for logs, e.g. ``S:c7-c3-c3-c3``."""
        return f"{self.space}:" + "-".join(get_op(op).short for op in self.ops)

    @classmethod
    def from_string(cls, text: str, in_channels: int, image_size: int | tuple[int, int]) -> Architecture:
        """Inverse of :meth:`to_string` (short codes or full op names, separated by ``-``)."""
        space, sep, body = text.strip().partition(":")
        if not sep or not body:
            raise ArchitectureError(f"arch string {text!r}: expected '<space>:<op>-<op>-...', e.g. 'S:c7-c3-c3-c3'")
        return cls(space, tuple(body.split("-")), in_channels, image_size)  # type: ignore[arg-type]

    def probabilities(self) -> tuple[tuple[float, ...], ...] | None:
        """softmax(β) per layer (AN-Eq. 11's weights), or None without β."""
        if self.beta is None:
            return None
        return tuple(_softmax(b) for b in self.beta)

    def __str__(self) -> str:
        return self.to_string()


def baseline_architecture(in_channels: int, image_size: int | tuple[int, int] = PAPER_IMAGE_SIZE) -> Architecture:
    """SplitNet's shallow encoder, [conv7x7, conv3x3, conv3x3, conv3x3] in space S (Table 1 baseline).

    Built with "same" padding (3 on the 7×7/4 stem, 1 on the 3×3s), ``bias=True`` and 2×2/2 max pools, at
    256×256 RGB it has 245,376 params (0.25M) and, by ``FlopCounterMode``, 416,022,528 FLOPs = 208,011,264
    MACs; adding the 557,056 bias adds gives 208,568,320, Table 1's "208.57M" (the paper counts as thop
    does). Padding 2 on the stem gives the same map at 256 but breaks shape agreement at other sizes.
    """
    return Architecture("S", BASELINE_OPS, in_channels, image_size)  # type: ignore[arg-type]


def resnet18_architecture(in_channels: int, image_size: int | tuple[int, int] = PAPER_IMAGE_SIZE) -> Architecture:
    """ResNet-18-style reference: the layout of ResNet-18 at half width, space R18 (``R18:b3-b3-...``).

    Stem conv7x7/2 + max pool 3x3/2, then 8 BasicBlocks in 4 stages of widths 32-64-128-256 (ResNet-18
    proper: 64-128-256-512); the topological-memory agent's F_vis / F_CNN (seed §3.3) use ResNet-18.
    """
    ops = tuple(R18.slots[i].candidates[0] for i in R18.searchable)
    return Architecture(R18.name, ops, in_channels, image_size)


REFERENCE_ARCHITECTURES: dict[str, Callable[[int, int | tuple[int, int]], Architecture]] = {
    "resnet18": resnet18_architecture,
    "splitnet": baseline_architecture,
}
"""Hand-designed encoders to compare searched ones with, by name (``autonav export --reference``)."""


def reference_architecture(
    name: str, in_channels: int, image_size: int | tuple[int, int] = PAPER_IMAGE_SIZE
) -> Architecture:
    """A reference encoder by name (``resnet18``, ``splitnet``); unknown names list the known ones."""
    if name not in REFERENCE_ARCHITECTURES:
        known = ", ".join(sorted(REFERENCE_ARCHITECTURES))
        raise ArchitectureError(f"reference: unknown reference architecture {name!r} (known: {known})")
    return REFERENCE_ARCHITECTURES[name](in_channels, image_size)


def _softmax(values: Sequence[float]) -> tuple[float, ...]:
    top = max(values)
    exps = [math.exp(v - top) for v in values]
    total = sum(exps)
    return tuple(e / total for e in exps)


def _check_beta(beta: object, num_choices: list[int]) -> tuple[tuple[float, ...], ...]:
    if not isinstance(beta, (list, tuple)) or len(beta) != len(num_choices):
        raise ArchitectureError(f"beta: expected {len(num_choices)} logit vectors, got {beta!r:.80}")
    out = []
    for layer, (row, n) in enumerate(zip(beta, num_choices)):
        ok = isinstance(row, (list, tuple)) and len(row) == n
        ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in row)
        if not ok:
            raise ArchitectureError(f"beta[{layer}]: expected {n} finite numbers, got {row!r:.80}")
        out.append(tuple(float(v) for v in row))
    return tuple(out)


# ---------------------------------------------------------------------------------------------------------
# JSON file


def git_commit() -> str | None:
    """The checkout's commit (with ``-dirty`` when modified), or None outside a git checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{commit}-dirty" if dirty else commit or None


def architecture_to_dict(
    arch: Architecture, *, feature_dim: int | None = None, provenance: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The JSON document for ``arch``: counts are measured on the standalone encoder at its size."""
    if feature_dim is not None:
        check_feature_dim(feature_dim)
    space = get_space(arch.space)
    encoder = Encoder(space, arch.ops, arch.in_channels, arch.image_size, feature_dim or 1)
    conv, head = encoder.complexity()
    layers, size = [], arch.image_size
    for slot, op, spec, module in zip(space.slots, space.full_ops(arch.ops), space.layer_specs(arch.in_channels),
                                      encoder.features):
        shape = output_shape(module, spec.in_channels, size)
        size = (shape[1], shape[2])
        layers.append({"slot": slot.name, "op": op, "searchable": slot.searchable, "in_channels": spec.in_channels,
                       "out_channels": spec.out_channels, "stride": spec.stride, "output_size": list(size)})
    probs = arch.probabilities()
    beta = None if arch.beta is None else [
        {"logits": list(b), "probs": [round(p, 6) for p in pr]} for b, pr in zip(arch.beta, probs or ())
    ]
    prov = {
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "autonav_version": __version__,
        "git_commit": git_commit(),
        **arch.provenance,
        **(provenance or {}),
    }
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "arch_string": arch.to_string(),
        "space": arch.space,
        "ops": list(arch.ops),
        "in_channels": arch.in_channels,
        "image_size": list(arch.image_size),
        "params": conv.params,
        "macs": conv.macs,
        "flops": conv.flops,
        "complexity": {
            "counter": "torch.utils.flop_counter.FlopCounterMode at batch 1; macs = flops / 2; "
                       "macs_with_bias adds one per biased output (the paper's / thop's convention)",
            "encoder": conv.to_dict(),
            "projection": head.to_dict() if feature_dim is not None else None,
            "feature_dim": feature_dim,
        },
        "layers": layers,
        "beta": beta,
        "provenance": prov,
    }


def save_architecture(
    arch: Architecture,
    path: str | Path,
    *,
    feature_dim: int | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``arch`` as JSON atomically (the search and ``autonav export`` both use this); returns it.

    ``provenance`` (e.g. ``{"config": ..., "seed": 3}``) is merged over ``arch.provenance``; the time,
    the autonav version and the git commit are always recorded.
    """
    document = architecture_to_dict(arch, feature_dim=feature_dim, provenance=provenance)
    atomic_write_json(path, document)
    return document


def architecture_from_dict(data: object, source: str = "<architecture>") -> Architecture:
    """Validate a parsed JSON document and build the Architecture; errors name ``source`` and the field."""
    try:
        if not isinstance(data, dict):
            raise ArchitectureError(f"expected a JSON object, got {type(data).__name__}")
        if data.get("format", FORMAT_NAME) != FORMAT_NAME:
            raise ArchitectureError(f"format: expected {FORMAT_NAME!r}, got {data.get('format')!r}")
        version = data.get("format_version")
        if version != FORMAT_VERSION:
            raise ArchitectureError(f"format_version: expected {FORMAT_VERSION}, got {version!r}")
        for key in ("space", "ops", "in_channels", "image_size"):
            if key not in data:
                raise ArchitectureError(f"{key}: required field is missing")
        if not isinstance(data["space"], str):
            raise ArchitectureError(f"space: expected a string, got {data['space']!r}")
        if not isinstance(data["ops"], list):
            raise ArchitectureError(f"ops: expected a list of op names, got {data['ops']!r}")
        beta = data.get("beta")
        if beta is not None:
            if not isinstance(beta, list) or not all(isinstance(row, dict) and "logits" in row for row in beta):
                raise ArchitectureError("beta: expected a list of {\"logits\": [...], \"probs\": [...]} per layer")
            beta = [row["logits"] for row in beta]
        provenance = data.get("provenance") or {}
        if not isinstance(provenance, dict):
            raise ArchitectureError(f"provenance: expected an object, got {type(provenance).__name__}")
        unknown = sorted(str(k) for k in data if k not in DOCUMENT_FIELDS)
        if unknown:
            raise ArchitectureError(f"{unknown[0]}: unknown field (known: {', '.join(DOCUMENT_FIELDS)})")
        arch = Architecture(data["space"], tuple(data["ops"]), data["in_channels"], data["image_size"],
                            beta, provenance)
        _check_consistent(arch, data)
        return arch
    except ArchitectureError as err:
        raise ArchitectureError(f"{source}: {err}") from None


def _check_consistent(arch: Architecture, data: dict[str, Any]) -> None:
    """``arch_string`` and ``layers`` restate ``ops``; a hand edit of one of them alone must not be ignored."""
    text = data.get("arch_string")
    if text is not None:
        if not isinstance(text, str):
            raise ArchitectureError(f"arch_string: expected a string, got {text!r:.80}")
        try:
            stated = Architecture.from_string(text, arch.in_channels, arch.image_size)
        except ArchitectureError as err:
            raise ArchitectureError(f"arch_string: {err}") from None
        if (stated.space, stated.ops) != (arch.space, arch.ops):
            raise ArchitectureError(f"arch_string: {text!r} contradicts space and ops ({arch.to_string()}); "
                                    "fix one of them")
    layers = data.get("layers")
    if layers is None:
        return
    space = get_space(arch.space)
    expected = [(slot.name, op) for slot, op in zip(space.slots, space.full_ops(arch.ops))]
    if not isinstance(layers, list) or not all(isinstance(row, dict) for row in layers):
        raise ArchitectureError("layers: expected a list of {\"slot\": ..., \"op\": ...} per layer")
    found = [(row.get("slot"), row.get("op")) for row in layers]
    for i in range(max(len(found), len(expected))):
        got = found[i] if i < len(found) else None
        want = expected[i] if i < len(expected) else None
        if got != want:
            raise ArchitectureError(f"layers[{i}]: {_layer_text(got)} contradicts space and ops, which give "
                                    f"{_layer_text(want)}; fix one of them")


def _layer_text(layer: tuple[Any, Any] | None) -> str:
    return "no layer" if layer is None else f"{layer[0]}={layer[1]}"


def load_architecture(path: str | Path) -> Architecture:
    """Read and validate an architecture JSON file (plain JSON; nothing is executed)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ArchitectureError(f"{path}: cannot read architecture file ({err.strerror})") from None
    try:
        data = json.loads(raw)
    except json.JSONDecodeError as err:
        raise ArchitectureError(f"{path}: not valid JSON (line {err.lineno}, column {err.colno})") from None
    except ValueError:  # not UTF-8 text, e.g. a pickle or checkpoint passed by mistake
        raise ArchitectureError(f"{path}: not valid JSON (not UTF-8 text)") from None
    except RecursionError:
        raise ArchitectureError(f"{path}: JSON nested too deeply to be an architecture file") from None
    return architecture_from_dict(data, str(path))


__all__ = [
    "Architecture",
    "FORMAT_VERSION",
    "REFERENCE_ARCHITECTURES",
    "architecture_from_dict",
    "architecture_to_dict",
    "baseline_architecture",
    "load_architecture",
    "reference_architecture",
    "resnet18_architecture",
    "save_architecture",
]
