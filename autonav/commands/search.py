"""`autonav search`: data collection, Stage 1 and Stage 2 of a named search; writes architecture.json."""

from __future__ import annotations

import argparse
import statistics

from autonav.config import seed_argument
from autonav.experiment import load_experiment_config


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("search", help="run a search (data, Stage 1, Stage 2) and export α*",
                                   description=__doc__)
    parser.add_argument("--config", required=True, help="search YAML, e.g. searches/quick.yaml")
    parser.add_argument("--out", required=True, help="output folder, e.g. runs/quick")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted search in --out")
    parser.add_argument("--seed", type=seed_argument, default=None, help="override the config's seed")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from autonav.utils.outputs import check_output_folder
    from autonav.utils.run_folder import claim_run_folder

    check_output_folder(args.out)
    config = load_experiment_config(args.config)
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    with claim_run_folder(args.out, "search"):  # before the heavy imports, so a refusal is instant
        from autonav.search.pipeline import run_search

        outcome = run_search(config, args.out, resume=args.resume, progress=not args.no_progress)
    from autonav.utils.distributed import is_main

    if is_main():  # under torchrun: one summary, from rank 0
        print(format_summary(outcome))
    return 0


def format_summary(outcome) -> str:  # noqa: ANN001 - SearchOutcome, imported lazily
    """The console summary: α* in one line, its cost, the final β table, where the files are."""
    lines = [
        "",
        f"derived architecture  {outcome.arch_string}   ({_derive_note(outcome.derive)})",
        f"params {outcome.params / 1e6:.3f}M   MACs {outcome.macs / 1e6:.2f}M   FLOPs {2 * outcome.macs / 1e6:.2f}M",
    ]
    cmp = outcome.comparison
    if cmp.random_losses:
        lines.append(f"D_V BC loss  derived {cmp.derived_loss:.4f}   rank {cmp.rank} of {len(cmp.random_losses) + 1} "
                     f"against uniformly random architectures (median {statistics.median(cmp.random_losses):.4f})")
    lines.append("final softmax(β):")
    for layer, (names, probs) in enumerate(zip(outcome.candidates, outcome.probabilities)):
        cells = "  ".join(f"{n}={p:.3f}" for n, p in zip(names, probs))
        lines.append(f"  layer {layer}: {cells}")
    out = outcome.out_dir
    lines += [
        f"architecture  {outcome.architecture_path}",
        f"beta plot     {out / 'beta_history.png'}",
        f"summary       {out / 'search_summary.json'}",
        f"tensorboard   tensorboard --logdir {out}",
    ]
    return "\n".join(lines)


def _derive_note(derive: dict) -> str:
    """How α* was chosen, in a few words (``search.derive``)."""
    if derive.get("rule", "beta") == "beta":
        return "argmax of β, AN-Eq. 14"
    return f"lowest D_V loss of {derive['scored']} paths scored, search.derive: {derive['rule']}"
