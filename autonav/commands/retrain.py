"""`autonav retrain`: train one architecture with an agent kind's retrain protocol (stages such as
auxiliary -> imitation -> DAgger -> PPO), for the kind ``--agent`` names.

    autonav retrain --arch runs/quick/architecture.json --config searches/quick.yaml --out runs/quick-retrain
    autonav retrain ... --stages aux,bc            # then later: --stages ppo (reads the earlier stages from --out)
    autonav retrain --agent KIND --arch A.json --config searches/KIND.yaml --out runs/KIND

Writes ``agent.pt`` (what `autonav eval` loads), per-stage folders with checkpoints and TensorBoard logs,
and ``retrain_summary.json``; ``--resume`` skips complete stages and continues an interrupted one.

``--agent`` names a kind of the agent registry (:mod:`autonav.agents`); each kind names its own stages and
brings its own flags, in an argument group of its own, and a flag of another kind is refused.
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from autonav.config import seed_argument

if TYPE_CHECKING:
    from autonav.experiment import ExperimentConfig
    from autonav.retrain.stages import RetrainOutcome
    from autonav.search_space import Architecture


def register(subparsers: argparse._SubParsersAction) -> None:
    from autonav.agents import add_option_flags, agent_kinds, get_agent_kind

    parser = subparsers.add_parser("retrain", help="retrain an architecture with an agent kind; writes agent.pt",
                                   description=" ".join(__doc__.splitlines()[:2]),
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog="\n".join(__doc__.splitlines()[3:6]))
    parser.add_argument("--arch", required=True, help="architecture JSON (from `autonav search` or `autonav export`)")
    parser.add_argument("--config", required=True, help="search YAML with an optional retrain: section")
    parser.add_argument("--out", required=True, help="output folder, e.g. runs/quick-retrain")
    parser.add_argument("--agent", default="gru", metavar="KIND",
                        help="; ".join(f"{name}: {get_agent_kind(name).summary}" for name in agent_kinds()))
    parser.add_argument("--stages", default=None,
                        help="comma-separated subset of the kind's stages (" + "; ".join(
                            f"{name}: {','.join(get_agent_kind(name).stages)}" for name in agent_kinds()) +
                        "; default: all that apply)")
    add_option_flags(parser, "retrain")
    parser.add_argument("--data-dir", default=None,
                        help="where frames and demonstrations are collected / reused (default: OUT/data)")
    parser.add_argument("--seed", type=seed_argument, default=None, help="override the config's seed")
    parser.add_argument("--resume", action="store_true", help="skip complete stages, continue an interrupted one")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from autonav.agents import RetrainRun, UnknownAgentError, get_agent_kind, options_from_args
    from autonav.errors import ConfigError
    from autonav.experiment import load_experiment_config
    from autonav.search_space import load_architecture
    from autonav.utils.outputs import check_output_folder

    try:
        kind = get_agent_kind(args.agent)
    except UnknownAgentError as err:
        raise ConfigError(f"--agent: {err}") from None
    options = options_from_args(kind, "retrain", args, f"this run is --agent {kind.name}")
    check_output_folder(args.out)
    if args.data_dir is not None:
        check_output_folder(args.data_dir, "--data-dir")
    arch = load_architecture(args.arch)
    config = load_experiment_config(args.config)
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    _check_architecture_file(arch, config, args.arch)
    _check_stated_space(arch, args.config, args.arch)
    run_settings = RetrainRun(out=args.out, stages=args.stages, data_dir=args.data_dir, resume=args.resume,
                              progress=not args.no_progress)
    outcome = kind.retrain(arch, config, run_settings, options)
    from autonav.utils.distributed import is_main

    if is_main():  # under torchrun: one summary, from rank 0
        print(format_summary(outcome))
    return 0


def _check_architecture_file(arch: Architecture, config: ExperimentConfig, path: str) -> None:
    """The retrain's input checks, with the file named: "in_channels: ..." alone does not say which file."""
    from autonav.errors import ArchitectureError
    from autonav.retrain.stages import check_architecture

    try:
        check_architecture(arch, config.sim)
    except ArchitectureError as err:
        raise ArchitectureError(f"{path}: {err}") from None


def _check_stated_space(arch: Architecture, config_path: str, arch_path: str) -> None:
    """Refuse a config whose ``encoder.space`` names another space than the architecture retrained.

    Why the raw file: the schema's default is S, so only a space the user wrote down can contradict; a
    retrain of an S architecture with ``encoder.space: L`` used to ignore the setting without a word.
    """
    from autonav.config import load_yaml
    from autonav.errors import ConfigError

    section = load_yaml(config_path).get("encoder")
    stated = section.get("space") if isinstance(section, dict) else None
    if stated is not None and stated != arch.space:
        raise ConfigError(f"{config_path}: encoder.space: {stated!r} contradicts {arch_path}, an architecture of "
                          f"space {arch.space} ({arch.to_string()}); remove encoder.space or set it to "
                          f"{arch.space!r}")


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
