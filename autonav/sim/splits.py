"""Fixed, disjoint scene-seed ranges so that evaluation always happens on scenes never trained on.

Scene ids look like ``procgen/00042``: the prefix names the generator (:func:`autonav.sim.scene.generate_scene`),
the number is its integer seed. The ranges are part of the on-disk contract (episode files store scene ids), so
they must never change once datasets exist.
"""

from __future__ import annotations

import re

from autonav.errors import EpisodeError

SPLITS: dict[str, range] = {
    "train": range(0, 80000),
    "val": range(80000, 90000),
    "test": range(90000, 100000),
}
"""Seed ranges per split; disjoint by construction (checked in tests)."""

SCENE_PREFIX = "procgen"
_ID_RE = re.compile(r"^procgen/(\d{5})$")


def scene_id(seed: int) -> str:
    """Canonical id of the procedural scene with this seed, e.g. ``procgen/00042``."""
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 100000:
        raise EpisodeError(f"scene seed {seed!r}: expected an int in [0, 100000)")
    return f"{SCENE_PREFIX}/{seed:05d}"


def parse_scene_id(s: str) -> int:
    """Seed of a scene id; raises :class:`EpisodeError` for anything that is not a known procedural scene."""
    match = _ID_RE.match(s) if isinstance(s, str) else None
    if match is None:
        raise EpisodeError(f"scene_id {s!r}: unknown scene (expected '{SCENE_PREFIX}/NNNNN', e.g. 'procgen/00042')")
    return int(match.group(1))


def split_of(seed: int) -> str:
    """Name of the split a seed belongs to; raises :class:`EpisodeError` outside every range."""
    for name, seeds in SPLITS.items():
        if seed in seeds:
            return name
    raise EpisodeError(f"scene seed {seed!r}: not in any split ({_describe_splits()})")


def scene_seeds(split: str, count: int) -> list[int]:
    """The first ``count`` seeds of ``split`` (a prefix, so small and large runs share scenes)."""
    if split not in SPLITS:
        raise EpisodeError(f"split {split!r}: unknown (known: {', '.join(SPLITS)})")
    seeds = SPLITS[split]
    if not 0 <= count <= len(seeds):
        raise EpisodeError(f"split {split!r}: count {count} outside [0, {len(seeds)}]")
    return list(seeds[:count])


def _describe_splits() -> str:
    return ", ".join(f"{k}=[{r.start}, {r.stop})" for k, r in SPLITS.items())
