"""``autonav export``: write an architecture JSON file, or check and print an existing one.

Examples::

    autonav export --space S --ops conv7x7,conv3x3,conv3x3,conv3x3 --in-channels 4 --image-size 64 --out arch.json
    autonav export --baseline --in-channels 3 --image-size 256 --out splitnet.json
    autonav export --reference resnet18 --in-channels 4 --image-size 64 --feature-dim 256 --out r18.json
    autonav export --arch-string L:s3e6-id-c1-p3-s5e3-s7e6-id --in-channels 4 --out l.json
    autonav export --check arch.json

The file is written by :func:`autonav.search_space.save_architecture`, the same function the search uses.
Invalid input raises :class:`~autonav.errors.ArchitectureError`; the CLI prints it on one line, exit 2.
"""

from __future__ import annotations

import argparse
from typing import Any

from autonav.errors import ArchitectureError
from autonav.search_space import (
    REFERENCE_ARCHITECTURES,
    Architecture,
    architecture_to_dict,
    baseline_architecture,
    reference_architecture,
    save_architecture,
)
from autonav.search_space.record import check_derived_fields
from autonav.utils.outputs import check_output_file


def register(subparsers: Any) -> None:
    """Add the ``export`` sub-command."""
    parser = subparsers.add_parser(
        "export",
        help="write or check an architecture JSON file",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.splitlines()[2:9]),
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--ops", help="comma-separated op names (or short codes), one per searchable layer")
    source.add_argument("--baseline", action="store_true", help="SplitNet's encoder, S:c7-c3-c3-c3")
    source.add_argument("--reference", metavar="NAME",
                        help=f"a hand-designed reference encoder: {', '.join(sorted(REFERENCE_ARCHITECTURES))}")
    source.add_argument("--arch-string", help="compact form such as S:c7-c3-c3-c3")
    source.add_argument("--check", metavar="FILE", help="validate an existing architecture file and print it")
    parser.add_argument("--space", help="search space of --ops (S or L)")
    parser.add_argument("--in-channels", type=int, default=4, help="1 depth, 3 RGB, 4 RGB-D (default 4)")
    parser.add_argument("--image-size", type=int, nargs="+", default=[64], metavar="N",
                        help="input side, or height and width (default 64)")
    parser.add_argument("--feature-dim", type=int, default=None, help="also count the flatten+linear projection")
    parser.add_argument("--out", help="output JSON file")
    parser.set_defaults(func=run)


def _image_size(values: list[int]) -> int | tuple[int, int]:
    if len(values) == 1:
        return values[0]
    if len(values) == 2:
        return (values[0], values[1])
    raise ArchitectureError(f"--image-size: expected 1 or 2 integers, got {len(values)}")


def _architecture(args: argparse.Namespace) -> Architecture:
    size = _image_size(args.image_size)
    if args.baseline:
        if args.space not in (None, "S"):
            raise ArchitectureError(f"--space: the baseline belongs to space S, not {args.space!r}")
        return baseline_architecture(args.in_channels, size)
    if args.reference:
        arch = reference_architecture(args.reference, args.in_channels, size)
        if args.space is not None and args.space != arch.space:
            raise ArchitectureError(f"--space: reference {args.reference!r} belongs to space {arch.space}, "
                                    f"not {args.space!r}")
        return arch
    if args.arch_string:
        arch = Architecture.from_string(args.arch_string, args.in_channels, size)
        if args.space is not None and args.space != arch.space:
            raise ArchitectureError(f"--space: {args.space!r} disagrees with the arch string's space {arch.space!r}")
        return arch
    if args.space is None:
        raise ArchitectureError("--space: required with --ops (S or L)")
    ops = tuple(op.strip() for op in args.ops.split(",") if op.strip())
    return Architecture(args.space, ops, args.in_channels, size)


def _print_summary(document: dict[str, Any], header: str) -> None:
    enc = document["complexity"]["encoder"]
    print(f"{header}: {document['arch_string']}  in_channels={document['in_channels']}  "
          f"image_size={'x'.join(map(str, document['image_size']))}")
    for layer in document["layers"]:
        mark = "*" if layer["searchable"] else " "
        print(f"  {mark} {layer['slot']:<6} {layer['op']:<14} {layer['in_channels']:>4} -> {layer['out_channels']:<4} "
              f"stride {layer['stride']}  out {layer['output_size'][0]}x{layer['output_size'][1]}")
    print(f"  encoder: params {enc['params']:,}  MACs {enc['macs']:,}  FLOPs {enc['flops']:,}  "
          f"MACs incl. bias adds {enc['macs_with_bias']:,} ({enc['macs_with_bias'] / 1e6:.2f}M)")
    head = document["complexity"].get("projection")
    if head:
        print(f"  projection ({document['complexity']['feature_dim']}): params {head['params']:,}  "
              f"MACs {head['macs']:,}  FLOPs {head['flops']:,}")
    if document.get("beta"):
        for i, row in enumerate(document["beta"]):
            print(f"  beta[{i}] probs " + " ".join(f"{p:.3f}" for p in row["probs"]))


def run(args: argparse.Namespace) -> int:
    """Write (or check) the file; returns 0, user errors raise ArchitectureError."""
    if args.check:
        if args.out:
            raise ArchitectureError("--out: not used with --check")
        arch = check_derived_fields(args.check)  # also recomputes the stated counts and layers
        _print_summary(architecture_to_dict(arch, feature_dim=args.feature_dim), f"{args.check}: ok")
        return 0
    if not args.out:
        raise ArchitectureError("--out: required to write an architecture file")
    check_output_file(args.out)  # never replace a device, FIFO or symlink; a read-only folder in one line
    arch = _architecture(args)
    provenance = {"command": "autonav export", "source": args.arch_string or args.ops or args.reference or "baseline"}
    document = save_architecture(arch, args.out, feature_dim=args.feature_dim, provenance=provenance)
    _print_summary(document, f"wrote {args.out}")
    return 0
