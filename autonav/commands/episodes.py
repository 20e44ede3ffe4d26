"""``autonav episodes``: generate a PointNav/ImageNav episode file, or check one.

    autonav episodes --split val --num 500 --out episodes/val.json.gz [--seed 0] [--bands easy,medium,hard]
    autonav episodes --split test --num 100 --scene-offset 500 --out episodes/fresh_test.json.gz
    autonav episodes --split val --num 500 --habitat-frame --out episodes/val_habitat.json.gz
    autonav episodes --check episodes/val.json.gz

The file records the scenes it uses (``scenes``) and how it was generated (``generator``), so that a
held-out set can be checked against another; ``--scene-offset`` starts past the scenes another set used.
Every file loads unchanged in habitat-lab's ``PointNavDatasetV1`` (docs/interop.md); ``--habitat-frame``
writes its poses in Habitat's y-up frame, and ``--check`` (like every reader here) converts them back.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from autonav.config import seed_argument
from autonav.utils.outputs import check_output_file

from autonav.episodes import (
    AUTONAV_FRAME,
    BANDS,
    HABITAT_FRAME,
    MIN_GEODESIC_RATIO,
    STRAIGHT_KEEP_FRACTION,
    Episode,
    generate_episodes,
    load_episodes,
    parse_bands,
    save_episodes,
    scene_ids_of,
    scene_range,
)
from autonav.errors import EpisodeError

EPISODES_PER_SCENE = 10


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("episodes", help="generate or check an episode dataset (Habitat JSON.gz format)")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--out", type=Path, help="write generated episodes to this .json.gz file")
    mode.add_argument("--check", type=Path, metavar="FILE", help="validate an existing episode file and summarise it")
    p.add_argument("--split", default="val", help="scene split: train, val or test (default: val)")
    p.add_argument("--num", type=int, default=500, help="number of episodes (default: 500)")
    p.add_argument("--seed", type=seed_argument, default=0, help="random seed (default: 0)")
    p.add_argument("--bands", default=",".join(BANDS), help=f"comma-separated difficulty bands (default: {','.join(BANDS)})")
    p.add_argument("--episodes-per-scene", type=int, default=EPISODES_PER_SCENE,
                   help=f"episodes drawn per scene; few, since scene-to-scene variance dominates a score "
                   f"(default: {EPISODES_PER_SCENE})")
    p.add_argument("--scene-offset", type=int, default=0, metavar="K",
                   help="skip the split's first K scenes, e.g. to hold out a test set disjoint from another "
                   "(default: 0)")
    p.add_argument(
        "--straight-fraction", type=float, default=STRAIGHT_KEEP_FRACTION,
        help=f"fraction of episodes allowed to be near-straight, geodesic/Euclidean < {MIN_GEODESIC_RATIO} "
        f"(default: {STRAIGHT_KEEP_FRACTION})",
    )
    p.add_argument("--habitat-frame", action="store_true",
                   help="write poses in Habitat's frame (y up, yaw about +y, quaternions [x, y, z, w]) instead of "
                   "autonav's z-up frame; the file says so and every autonav reader converts it back")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.check is not None:
        if args.habitat_frame:
            raise EpisodeError("--habitat-frame: only with --out (--check reads the frame from the file)")
        episodes = load_episodes(args.check)
        print(f"{args.check}: {len(episodes)} valid episodes; {_describe(episodes)}")
        return 0
    if not str(args.out).endswith(".json.gz"):
        raise EpisodeError(f"--out {args.out}: expected a .json.gz file name")
    check_output_file(args.out)  # a device, FIFO, symlink or unwritable folder: refused before any work
    if not 0.0 <= args.straight_fraction <= 1.0:
        raise EpisodeError(f"--straight-fraction: expected a value in [0, 1], got {args.straight_fraction}")
    for flag, value, low in (("--num", args.num, 1), ("--episodes-per-scene", args.episodes_per_scene, 1),
                             ("--scene-offset", args.scene_offset, 0)):
        if value < low:
            raise EpisodeError(f"{flag}: expected >= {low}, got {value}")
    bands = parse_bands(args.bands)
    scene_range(args.split, args.scene_offset, 1)  # the split and offset, before the progress bar
    with tqdm(total=args.num, desc=f"episodes {args.split}", unit="ep") as bar:
        episodes = generate_episodes(
            args.split, args.num, seed=args.seed, bands=bands, episodes_per_scene=args.episodes_per_scene,
            straight_keep_fraction=args.straight_fraction, progress=bar.update, scene_offset=args.scene_offset,
        )
    generator = {"split": args.split, "seed": args.seed, "bands": bands, "episodes_per_scene": args.episodes_per_scene,
                 "scene_offset": args.scene_offset, "straight_fraction": args.straight_fraction}
    frame = HABITAT_FRAME if args.habitat_frame else AUTONAV_FRAME
    save_episodes(args.out, episodes, generator=generator, frame=frame)
    print(f"wrote {args.out}: {len(episodes)} episodes; {_describe(episodes)}")
    return 0


def _describe(episodes: list[Episode]) -> str:
    bands = Counter(str(ep.info.get("difficulty", "?")) for ep in episodes)
    straight = sum(
        1 for ep in episodes
        if ep.info.get("euclidean_distance") and ep.info.get("geodesic_distance") is not None
        and ep.info["geodesic_distance"] / ep.info["euclidean_distance"] < MIN_GEODESIC_RATIO
    )
    band_text = ", ".join(f"{k} {v}" for k, v in sorted(bands.items()))
    ids = scene_ids_of(episodes)
    span = f"{ids[0]} ... {ids[-1]}" if len(ids) > 1 else ids[0]
    return f"{len(ids)} scenes ({span}); {band_text}; near-straight {straight}"
