"""The architecture JSON file: what the search writes and what ``autonav export`` writes and checks.

Plain data only (``json.loads``; loading never executes code), with a format version, the space, one op
name per searchable layer, input channels and size, params / MACs / FLOPs at that size (measured on the
standalone encoder, built here for the count), optionally β and softmax(β) per layer, and provenance.
:func:`load_architecture` validates every field and raises :class:`~autonav.errors.ArchitectureError` with
a one-line message naming the field.

The top layer of the package: the :class:`~autonav.search_space.architecture.Architecture` it records is a
torch-free value, the counts it writes need the encoder.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from autonav import __version__
from autonav.config import first_difference
from autonav.errors import ArchitectureError
from autonav.search_space.architecture import Architecture, check_feature_dim
from autonav.search_space.blocks import output_shape
from autonav.search_space.encoder import Encoder
from autonav.search_space.spaces import get_space
from autonav.utils.files import atomic_write_json

FORMAT_NAME = "autonav-architecture"
FORMAT_VERSION = 1

DOCUMENT_FIELDS: tuple[str, ...] = (
    "format", "format_version", "arch_string", "space", "ops", "in_channels", "image_size", "params", "macs",
    "flops", "complexity", "layers", "beta", "provenance",
)
"""Top-level fields of an architecture file (:func:`architecture_to_dict`); any other is refused."""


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


DERIVED_FIELDS: tuple[str, ...] = ("params", "macs", "flops", "complexity", "layers")
"""Fields an architecture file states but :func:`architecture_to_dict` derives from ``space``/``ops``/sizes."""


def check_derived_fields(path: str | Path) -> Architecture:
    """Load ``path`` and recompute its counts and layer table; refuse the first stated value that differs.

    Why: :func:`load_architecture` trusts only ``space``/``ops``/sizes, so a file whose ``params`` were NaN,
    whose layers claimed 999 output channels or whose ``complexity`` was a string passed ``export --check``.
    """
    arch = load_architecture(path)
    data = json.loads(Path(path).read_bytes())
    stated_complexity = data.get("complexity")
    feature_dim = stated_complexity.get("feature_dim") if isinstance(stated_complexity, dict) else None
    if feature_dim is not None and (isinstance(feature_dim, bool) or not isinstance(feature_dim, int)
                                    or feature_dim < 1):
        raise ArchitectureError(f"{path}: complexity.feature_dim: expected an int >= 1, got {feature_dim!r:.60}")
    recomputed = architecture_to_dict(arch, feature_dim=feature_dim)
    stated = {key: _without_prose(data[key]) for key in DERIVED_FIELDS if key in data}
    found = first_difference(stated, {key: _without_prose(recomputed[key]) for key in stated})
    if found is not None:  # NaN differs from every count, a string from a mapping
        where, was, now = found
        raise ArchitectureError(f"{path}: {where}: the file states {was!r:.60}, recomputed from space and ops: "
                                f"{now!r:.60}; re-export the file")
    return arch


def _without_prose(value: Any) -> Any:
    """``complexity`` without its ``counter`` text (a description of the counting, not a count)."""
    return {k: v for k, v in value.items() if k != "counter"} if isinstance(value, dict) else value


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
    "DERIVED_FIELDS",
    "DOCUMENT_FIELDS",
    "check_derived_fields",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "architecture_from_dict",
    "architecture_to_dict",
    "git_commit",
    "load_architecture",
    "save_architecture",
]
