"""`autonav retrain`: train one architecture with the retrain protocol (auxiliary -> BC -> DAgger -> PPO).

    autonav retrain --arch runs/quick/architecture.json --config searches/quick.yaml --out runs/quick-retrain
    autonav retrain --arch baseline.json --config searches/quick.yaml --out runs/blind --blind
    autonav retrain ... --stages aux,bc            # then later: --stages ppo (reads aux/ and bc/ from --out)
    autonav retrain ... --inherit-supernet runs/quick  # encoder weights from the search's supernet, no Stage 1
    autonav retrain --agent topological --arch A.json --config searches/imagenav-topological.yaml --out runs/topo

Writes ``agent.pt`` (what `autonav eval` loads), per-stage folders with checkpoints and TensorBoard logs,
and ``retrain_summary.json``; ``--resume`` skips complete stages and continues an interrupted one.
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from autonav.retrain.stages import RetrainOutcome
    from autonav.search.config import SearchConfig
    from autonav.search_space import Architecture


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("retrain", help="retrain an architecture: auxiliary -> BC -> PPO; writes agent.pt",
                                   description=__doc__.splitlines()[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog="\n".join(__doc__.splitlines()[2:7]))
    parser.add_argument("--arch", required=True, help="architecture JSON (from `autonav search` or `autonav export`)")
    parser.add_argument("--config", required=True, help="search YAML with an optional retrain: section")
    parser.add_argument("--out", required=True, help="output folder, e.g. runs/quick-retrain")
    parser.add_argument("--agent", choices=("gru", "topological"), default="gru",
                        help="gru: the PointNav GRU policy (default); topological: the ImageNav topological-memory "
                             "agent with this architecture as its visual encoder F_vis")
    parser.add_argument("--stages", default=None,
                        help="comma-separated subset of aux,bc,dagger,ppo (topological: aux,loc,il,dagger,ppo; default: all)")
    parser.add_argument("--no-memory", action="store_true",
                        help="topological agent: the memory-less baseline (same actor and recurrent cell, no graph)")
    parser.add_argument("--vis-from", metavar="RUN_DIR", default=None,
                        help="topological agent: adopt F_vis's Stage 1 from RUN_DIR/aux/encoder.pt (e.g. a PointNav "
                             "retrain of the same architecture) instead of training it")
    parser.add_argument("--loc-from", metavar="RUN_DIR", default=None,
                        help="topological agent: adopt the localisation network of another topological run")
    parser.add_argument("--loc-arch", default=None,
                        help="topological agent: architecture JSON of the localisation network's CNN "
                             "(default: the SplitNet baseline)")
    parser.add_argument("--blind", action="store_true", help="control agent: the encoder sees only zeros")
    parser.add_argument("--inherit-supernet", metavar="RUN_DIR", default=None,
                        help="take the encoder's weights from RUN_DIR/stage1/encoder.pt instead of Stage 1")
    parser.add_argument("--data-dir", default=None,
                        help="where frames and demonstrations are collected / reused (default: OUT/data)")
    parser.add_argument("--seed", type=int, default=None, help="override the config's seed")
    parser.add_argument("--resume", action="store_true", help="skip complete stages, continue an interrupted one")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from autonav.errors import ConfigError
    from autonav.retrain.stages import parse_stages, run_retrain
    from autonav.search.config import load_search_config
    from autonav.search_space import load_architecture
    from autonav.utils.run_folder import claim_run_folder

    arch = load_architecture(args.arch)
    config = load_search_config(args.config)
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    _check_architecture_file(arch, config, args.arch)
    if args.agent == "topological":
        return _run_topological(args, arch, config)
    if args.no_memory or args.loc_arch or args.vis_from or args.loc_from:
        raise ConfigError("--no-memory, --loc-arch, --vis-from and --loc-from: only with --agent topological")
    stages = parse_stages(args.stages, args.blind, args.inherit_supernet is not None)
    with claim_run_folder(args.out, "retrain"):
        outcome = run_retrain(arch, config, args.out, stages=stages, blind=args.blind,
                              inherit_supernet=args.inherit_supernet, data_dir=args.data_dir, resume=args.resume,
                              progress=not args.no_progress)
    print(format_summary(outcome))
    return 0


def _check_architecture_file(arch: Architecture, config: SearchConfig, path: str) -> None:
    """The retrain's input checks, with the file named: "in_channels: ..." alone does not say which file."""
    from autonav.errors import ArchitectureError
    from autonav.retrain.stages import check_architecture

    try:
        check_architecture(arch, config)
    except ArchitectureError as err:
        raise ArchitectureError(f"{path}: {err}") from None


def _run_topological(args: argparse.Namespace, arch: Architecture, config: SearchConfig) -> int:
    from autonav.errors import ConfigError
    from autonav.search_space import load_architecture
    from autonav.topological.stages import parse_topological_stages, run_topological_retrain
    from autonav.utils.run_folder import claim_run_folder

    if args.blind or args.inherit_supernet:
        raise ConfigError("--blind and --inherit-supernet: only for the GRU agent (--agent gru)")
    memory = not args.no_memory
    if args.loc_arch and not memory:
        raise ConfigError("--loc-arch: the memory-less agent (--no-memory) has no localisation network")
    loc_arch = load_architecture(args.loc_arch) if args.loc_arch else None
    if loc_arch is not None:
        _check_architecture_file(loc_arch, config, args.loc_arch)
    stages = parse_topological_stages(args.stages, memory)
    with claim_run_folder(args.out, "retrain-topological"):
        outcome = run_topological_retrain(arch, config, args.out, stages=stages, memory=memory, loc_arch=loc_arch,
                                          data_dir=args.data_dir, vis_from=args.vis_from, loc_from=args.loc_from,
                                          resume=args.resume, progress=not args.no_progress)
    print(format_summary(outcome))
    return 0


def format_summary(outcome: RetrainOutcome) -> str:
    """The console summary: what ran, the validation numbers after each stage, where the files are."""

    def fmt(v: float | None) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"

    lines = [
        "",
        f"architecture  {outcome.arch_string}   params {outcome.params / 1e6:.3f}M   MACs {outcome.macs / 1e6:.2f}M",
        f"stages run    {','.join(outcome.stages_run) or '-'}"
        + (f"   (skipped, complete: {','.join(outcome.stages_skipped)})" if outcome.stages_skipped else ""),
        f"reached       {outcome.stage_reached or '-'}",
    ]
    for stage, means in outcome.validation.items():
        lines.append(f"val after {stage:<4} success {fmt(means.get('success'))}   spl {fmt(means.get('spl'))}   "
                     f"soft_spl {fmt(means.get('soft_spl'))}")
    out = outcome.out_dir
    if outcome.agent_path is not None:
        lines.append(f"agent         {outcome.agent_path}   (autonav eval --checkpoint {outcome.agent_path} ...)")
    lines += [f"summary       {out / 'retrain_summary.json'}", f"tensorboard   tensorboard --logdir {out}"]
    return "\n".join(lines)
