"""``autonav episodes``: generate a PointNav/ImageNav episode file, or check one.

    autonav episodes --split val --num 500 --out episodes/val.json.gz [--seed 0] [--bands easy,medium,hard]
    autonav episodes --check episodes/val.json.gz
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from autonav.episodes import BANDS, MIN_GEODESIC_RATIO, STRAIGHT_KEEP_FRACTION, generate_episodes, load_episodes, parse_bands, save_episodes
from autonav.errors import EpisodeError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("episodes", help="generate or check an episode dataset (Habitat JSON.gz format)")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--out", type=Path, help="write generated episodes to this .json.gz file")
    mode.add_argument("--check", type=Path, metavar="FILE", help="validate an existing episode file and summarise it")
    p.add_argument("--split", default="val", help="scene split: train, val or test (default: val)")
    p.add_argument("--num", type=int, default=500, help="number of episodes (default: 500)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--bands", default=",".join(BANDS), help=f"comma-separated difficulty bands (default: {','.join(BANDS)})")
    p.add_argument("--episodes-per-scene", type=int, default=50, help="episodes drawn per scene (default: 50)")
    p.add_argument(
        "--straight-fraction", type=float, default=STRAIGHT_KEEP_FRACTION,
        help=f"fraction of episodes allowed to be near-straight, geodesic/Euclidean < {MIN_GEODESIC_RATIO} "
        f"(default: {STRAIGHT_KEEP_FRACTION})",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.check is not None:
        episodes = load_episodes(args.check)
        print(f"{args.check}: {len(episodes)} valid episodes; {_describe(episodes)}")
        return 0
    if not str(args.out).endswith(".json.gz"):
        raise EpisodeError(f"--out {args.out}: expected a .json.gz file name")
    if not 0.0 <= args.straight_fraction <= 1.0:
        raise EpisodeError(f"--straight-fraction: expected a value in [0, 1], got {args.straight_fraction}")
    bands = parse_bands(args.bands)
    with tqdm(total=args.num, desc=f"episodes {args.split}", unit="ep") as bar:
        episodes = generate_episodes(
            args.split, args.num, seed=args.seed, bands=bands, episodes_per_scene=args.episodes_per_scene,
            straight_keep_fraction=args.straight_fraction, progress=bar.update,
        )
    save_episodes(args.out, episodes)
    print(f"wrote {args.out}: {len(episodes)} episodes; {_describe(episodes)}")
    return 0


def _describe(episodes: list) -> str:
    bands = Counter(str(ep.info.get("difficulty", "?")) for ep in episodes)
    scenes = len({ep.scene_id for ep in episodes})
    straight = sum(
        1 for ep in episodes
        if ep.info.get("euclidean_distance") and ep.info["geodesic_distance"] / ep.info["euclidean_distance"] < MIN_GEODESIC_RATIO
    )
    band_text = ", ".join(f"{k} {v}" for k, v in sorted(bands.items()))
    return f"{scenes} scenes; {band_text}; near-straight {straight}"
