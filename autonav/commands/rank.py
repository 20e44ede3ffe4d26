"""`autonav rank`: the ranking study. Does a search's supernet order encoders as training each one alone does?

Each architecture of a sample of the config's space (SplitNet, the two corners, each ``--search``'s α*, and
``--archs`` uniform draws) is trained alone at the config's Stage 1 and BC budget, scored by its BC NLL on
held-out demonstrations and by Success / SPL on the same ``test`` episodes; each ``--search`` folder scores
them all by the D_V BC loss through its frozen supernet and policy. The study folder gets ``table.md``
(Kendall τ and Spearman ρ with bootstrap 95% CIs, the top-5 overlap, the standalone ranks of α* and of
SplitNet, the best architecture of the sample against SplitNet, paired), ``results.json`` and
``scatter.png``. Every (architecture, seed) is a trial that resumes; ``--ray`` runs them on Ray.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _positive(name: str, low: int, high: int):  # noqa: ANN202 - an argparse type
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{name}: {value} is outside [{low}, {high}]")
        return value

    return parse


def register(subparsers: argparse._SubParsersAction) -> None:
    from autonav.utils.trials import add_ray_arguments

    parser = subparsers.add_parser("rank", help="the ranking study: supernet scores against standalone training",
                                   description=__doc__)
    parser.add_argument("--config", required=True, type=Path,
                        help="experiment YAML whose Stage 1 and BC budget every trial trains at, e.g. searches/compare.yaml")
    parser.add_argument("--out", required=True, type=Path, help="the study folder, e.g. runs/ranking")
    parser.add_argument("--search", type=Path, action="append", default=[],
                        help="a finished `autonav search` folder: its α* joins the sample and its supernet scores "
                             "every architecture (repeatable)")
    parser.add_argument("--archs", type=_positive("--archs", 0, 10**6), default=24,
                        help="uniformly drawn architectures (default 24)")
    parser.add_argument("--arch-seed", type=_positive("--arch-seed", 0, 2**32 - 1), default=0,
                        help="seed of the uniform draw")
    parser.add_argument("--seeds", type=_positive("--seeds", 1, 1000), default=1,
                        help="training seeds per architecture (default 1)")
    parser.add_argument("--episodes", type=_positive("--episodes", 1, 100_000), default=200,
                        help="test episodes, the same for every architecture (default 200)")
    parser.add_argument("--episodes-per-scene", type=_positive("--episodes-per-scene", 1, 1000), default=4,
                        help="test episodes per unseen scene (default 4: 200 episodes over 50 scenes)")
    parser.add_argument("--episode-seed", type=_positive("--episode-seed", 0, 2**32 - 1), default=0,
                        help="seed of the test episodes and the held-out demonstrations")
    parser.add_argument("--heldout", type=_positive("--heldout", 2, 100_000), default=200,
                        help="held-out demonstrations on val scenes for the BC NLL (default 200)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key (dotted), e.g. auxiliary.iterations=400")
    parser.add_argument("--noise-archs", type=_positive("--noise-archs", 0, 10**6), default=0,
                        help="train the first N architectures (SplitNet and the corners first) at one more seed, "
                             "to measure the seed-to-seed noise that bounds τ (default 0)")
    parser.add_argument("--report-only", action="store_true", help="tabulate the finished trials; train nothing")
    parser.add_argument("--progress", action="store_true", help="progress bars inside the trials")
    add_ray_arguments(parser, "the (architecture, seed) trials")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from autonav.studies.ranking import RankOptions, markdown, run_study

    options = RankOptions(config=Path(args.config), out=Path(args.out).resolve(), archs=args.archs,
                          arch_seed=args.arch_seed, searches=tuple(Path(s) for s in args.search), seeds=args.seeds,
                          episodes=args.episodes, episodes_per_scene=args.episodes_per_scene,
                          episode_seed=args.episode_seed, heldout=args.heldout, overrides=tuple(args.set),
                          noise_archs=args.noise_archs, report_only=args.report_only, progress=args.progress, ray=args.ray,
                          max_retries=args.max_retries, trial_cpus=args.trial_cpus)
    print(markdown(run_study(options)))
    return 0
