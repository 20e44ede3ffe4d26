"""Procedural multi-room floor plans as pure data.

A :class:`SceneSpec` holds everything needed to rebuild a scene: room rectangles, doorways, wall boxes,
clutter boxes and cylinders, and per-room appearance (colours and procedural texture parameters). It holds
no simulator handles, so it can be compared, hashed, pickled and written by hand (tests build small scenes
with a known geodesic answer).

:func:`generate_scene` makes one from an integer seed by binary space partitioning:

* the footprint (6-15 m per side) is split recursively into 3-7 rectangular rooms of at least
  ``MIN_ROOM_SIDE`` per side;
* every split line gets one doorway between two rooms that face each other across it, so by induction over
  the partition tree every room is reachable from every other;
* each room draws its own walls as thin "skins" just inside its rectangle (two skins back to back make one
  0.1 m partition), which lets the two faces of a partition carry the two rooms' different appearance;
* clutter keeps a clearance of ``CLUTTER_CLEARANCE`` from walls, other clutter and doorways; inflated by the
  agent radius the obstacles stay convex and mutually disjoint, so free space stays connected.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field

import numpy as np

WALL_HEIGHT = 2.5
"""Wall height in metres (the camera sits at 1.25 m)."""
WALL_THICKNESS = 0.1
"""Total thickness of a partition between two rooms (two skins of half this each)."""
MIN_ROOM_SIDE = 2.6
"""Shortest room side; with doors at most 1.0 m wide this guarantees a doorway fits on every split line."""
DOOR_WIDTH_RANGE = (0.8, 1.0)
DOOR_MARGIN = 0.15
"""Distance kept between a door jamb and the end of the shared wall."""
CLUTTER_CLEARANCE = 0.45
"""Gap kept around clutter (> 2 agent radii + a margin), so inflated obstacles never touch each other."""
DOOR_KEEPOUT = 0.8
"""Clutter keeps this far (plus its own size) from a doorway centre, so doorways stay passable."""
PATTERNS = ("plain", "stripes", "checker", "noise", "grid")


@dataclass(frozen=True)
class Texture:
    """Parameters of a procedural texture (rendered to a PNG by :mod:`autonav.sim.textures`)."""

    pattern: str
    """One of :data:`PATTERNS`."""
    color: tuple[float, float, float]
    """Base RGB colour in [0, 1]."""
    color2: tuple[float, float, float]
    """Second colour of stripes / checker / grid lines; noise modulates between the two."""
    scale: int = 8
    """Number of pattern periods across the texture."""
    seed: int = 0
    """Seed of the noise pattern."""


@dataclass(frozen=True)
class Appearance:
    """How one room looks: its wall, floor and clutter textures."""

    wall: Texture
    floor: Texture
    clutter: Texture


@dataclass(frozen=True)
class Room:
    """An axis-aligned rectangular room; walls are drawn just inside the rectangle."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    def contains(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1


@dataclass(frozen=True)
class Door:
    """A doorway: a gap of ``width`` centred at (x, y) in a wall running along ``axis`` ('x' or 'y')."""

    x: float
    y: float
    width: float
    axis: str
    rooms: tuple[int, int]


@dataclass(frozen=True)
class Box:
    """A box obstacle standing on the floor: centre (x, y), half extents, height, yaw about +z."""

    x: float
    y: float
    hx: float
    hy: float
    height: float
    yaw: float = 0.0
    room: int = 0
    """Index of the room whose appearance it takes."""


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder obstacle standing on the floor."""

    x: float
    y: float
    radius: float
    height: float
    room: int = 0


@dataclass(frozen=True)
class SceneSpec:
    """A complete scene as plain data; equal specs render identically."""

    rooms: tuple[Room, ...]
    walls: tuple[Box, ...]
    doors: tuple[Door, ...] = ()
    boxes: tuple[Box, ...] = ()
    cylinders: tuple[Cylinder, ...] = ()
    appearance: tuple[Appearance, ...] = ()
    """One per room; rooms without an entry use :func:`default_appearance`."""
    wall_height: float = WALL_HEIGHT
    seed: int | None = None
    """Generator seed, ``None`` for a hand-made scene."""
    ceiling: bool = True
    bounds: tuple[float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0))
    """(x0, y0, x1, y1) of the footprint; derived from the rooms when left at zeros."""

    def __post_init__(self) -> None:
        if not self.rooms:
            raise ValueError("SceneSpec needs at least one room")
        if self.bounds == (0.0, 0.0, 0.0, 0.0):
            b = (
                min(r.x0 for r in self.rooms),
                min(r.y0 for r in self.rooms),
                max(r.x1 for r in self.rooms),
                max(r.y1 for r in self.rooms),
            )
            object.__setattr__(self, "bounds", b)

    def appearance_of(self, room: int) -> Appearance:
        """Appearance of room ``room`` (a neutral default for hand-made scenes that give none)."""
        if 0 <= room < len(self.appearance):
            return self.appearance[room]
        return default_appearance()

    def room_at(self, x: float, y: float) -> int:
        """Index of the room containing (x, y), or -1 outside every room."""
        for i, room in enumerate(self.rooms):
            if room.contains(x, y):
                return i
        return -1


def default_appearance() -> Appearance:
    """Neutral grey look for hand-built scenes."""
    grey, dark = (0.7, 0.7, 0.7), (0.45, 0.45, 0.45)
    return Appearance(
        wall=Texture("plain", grey, grey),
        floor=Texture("checker", dark, grey, scale=8),
        clutter=Texture("plain", (0.6, 0.4, 0.3), (0.6, 0.4, 0.3)),
    )


def room_walls(
    room: Room, index: int, doors: tuple[Door, ...] | list[Door], height: float = WALL_HEIGHT
) -> list[Box]:
    """The four wall skins of ``room`` (thickness WALL_THICKNESS / 2, inside the rectangle), cut at doors.

    Public so that hand-made scenes get walls consistent with generated ones.
    """
    t = WALL_THICKNESS / 2
    sides = [  # (axis, fixed coordinate of the rectangle edge, skin centre coordinate, lo, hi)
        ("x", room.y0, room.y0 + t / 2, room.x0, room.x1),
        ("x", room.y1, room.y1 - t / 2, room.x0, room.x1),
        ("y", room.x0, room.x0 + t / 2, room.y0, room.y1),
        ("y", room.x1, room.x1 - t / 2, room.y0, room.y1),
    ]
    boxes: list[Box] = []
    for axis, edge, centre, lo, hi in sides:
        gaps = []
        for d in doors:
            on_line = abs((d.y if axis == "x" else d.x) - edge) < 1e-6 and d.axis == axis
            if on_line:
                c = d.x if axis == "x" else d.y
                gaps.append((c - d.width / 2, c + d.width / 2))
        for a, b in _subtract_intervals(lo, hi, gaps):
            if b - a < 1e-6:
                continue
            mid, half = (a + b) / 2, (b - a) / 2
            if axis == "x":
                boxes.append(Box(mid, centre, half, t / 2, height, 0.0, index))
            else:
                boxes.append(Box(centre, mid, t / 2, half, height, 0.0, index))
    return boxes


def generate_scene(seed: int) -> SceneSpec:
    """Deterministic procedural scene for ``seed`` (any non-negative int; see :mod:`autonav.sim.splits`)."""
    rng = np.random.default_rng([seed, 0x5CE7E])
    width, depth = (float(v) for v in np.round(rng.uniform(6.0, 15.0, size=2), 2))
    max_rooms = int(min(7, max(3, (width * depth) // 14)))
    n_rooms = int(rng.integers(3, max_rooms + 1))
    rooms, splits = _partition(rng, (0.0, 0.0, width, depth), n_rooms)
    doors = tuple(_place_door(rng, rooms, s) for s in splits)
    walls: list[Box] = []
    for i, room in enumerate(rooms):
        walls.extend(room_walls(room, i, doors))
    boxes, cylinders = _place_clutter(rng, rooms, doors)
    appearance = _appearances(rng, len(rooms))
    return SceneSpec(
        rooms=tuple(rooms),
        walls=tuple(walls),
        doors=doors,
        boxes=tuple(boxes),
        cylinders=tuple(cylinders),
        appearance=appearance,
        seed=int(seed),
        bounds=(0.0, 0.0, width, depth),
    )


@dataclass(frozen=True)
class _Split:
    axis: str  # direction the split line runs along
    coord: float  # fixed coordinate of the line
    lo: float
    hi: float


def _partition(
    rng: np.random.Generator, rect: tuple[float, float, float, float], n_rooms: int
) -> tuple[list[Room], list[_Split]]:
    rects = [rect]
    splits: list[_Split] = []
    while len(rects) < n_rooms:
        splittable = [r for r in rects if max(r[2] - r[0], r[3] - r[1]) >= 2 * MIN_ROOM_SIDE]
        if not splittable:
            break
        r = max(splittable, key=lambda q: (q[2] - q[0]) * (q[3] - q[1]))
        rects.remove(r)
        x0, y0, x1, y1 = r
        w, h = x1 - x0, y1 - y0
        can_x, can_y = w >= 2 * MIN_ROOM_SIDE, h >= 2 * MIN_ROOM_SIDE
        cut_x = can_x and (not can_y or rng.random() < w / (w + h))
        if cut_x:  # vertical line x = c, running along y
            c = round(float(rng.uniform(x0 + MIN_ROOM_SIDE, x1 - MIN_ROOM_SIDE)), 2)
            rects += [(x0, y0, c, y1), (c, y0, x1, y1)]
            splits.append(_Split("y", c, y0, y1))
        else:
            c = round(float(rng.uniform(y0 + MIN_ROOM_SIDE, y1 - MIN_ROOM_SIDE)), 2)
            rects += [(x0, y0, x1, c), (x0, c, x1, y1)]
            splits.append(_Split("x", c, x0, x1))
    rects.sort(key=lambda q: (q[1], q[0]))
    return [Room(*q) for q in rects], splits


def _place_door(rng: np.random.Generator, rooms: list[Room], s: _Split) -> Door:
    """One doorway on split line ``s`` between two rooms facing each other across it."""
    below, above = [], []
    for i, r in enumerate(rooms):
        lo, hi = (r.x0, r.x1) if s.axis == "x" else (r.y0, r.y1)
        far_lo, far_hi = (r.y0, r.y1) if s.axis == "x" else (r.x0, r.x1)
        if lo >= s.hi - 1e-9 or hi <= s.lo + 1e-9:
            continue
        if abs(far_hi - s.coord) < 1e-9:
            below.append((i, lo, hi))
        elif abs(far_lo - s.coord) < 1e-9:
            above.append((i, lo, hi))
    width = round(float(rng.uniform(*DOOR_WIDTH_RANGE)), 2)
    need = width + 2 * DOOR_MARGIN
    pairs = []
    for ia, alo, ahi in below:
        for ib, blo, bhi in above:
            lo, hi = max(alo, blo), min(ahi, bhi)
            if hi - lo >= need:
                pairs.append((ia, ib, lo, hi))
    if not pairs:  # cannot happen with MIN_ROOM_SIDE >= 2 * need; kept as a loud guard
        raise RuntimeError(f"no doorway fits on split {s}")
    ia, ib, lo, hi = pairs[int(rng.integers(len(pairs)))]
    c = round(float(rng.uniform(lo + need / 2, hi - need / 2)), 2)
    x, y = (c, s.coord) if s.axis == "x" else (s.coord, c)
    return Door(x, y, width, s.axis, (ia, ib))


def _place_clutter(
    rng: np.random.Generator, rooms: list[Room], doors: tuple[Door, ...]
) -> tuple[list[Box], list[Cylinder]]:
    boxes: list[Box] = []
    cylinders: list[Cylinder] = []
    placed: list[tuple[float, float, float]] = []  # (x, y, bounding radius)
    for i, room in enumerate(rooms):
        count = int(rng.integers(1, 5))
        for _ in range(count):
            for _attempt in range(15):
                is_box = rng.random() < 0.6
                if is_box:
                    hx, hy = (float(v) for v in np.round(rng.uniform(0.15, 0.5, size=2), 2))
                    yaw = 0.0 if rng.random() < 0.5 else round(float(rng.uniform(-math.pi, math.pi)), 3)
                    rad = math.hypot(hx, hy)
                    height = round(float(rng.uniform(0.3, 1.4)), 2)
                else:
                    rad = round(float(rng.uniform(0.12, 0.35)), 2)
                    height = round(float(rng.uniform(0.4, 1.6)), 2)
                margin = rad + CLUTTER_CLEARANCE + WALL_THICKNESS / 2
                if room.x1 - room.x0 <= 2 * margin or room.y1 - room.y0 <= 2 * margin:
                    continue
                x = round(float(rng.uniform(room.x0 + margin, room.x1 - margin)), 2)
                y = round(float(rng.uniform(room.y0 + margin, room.y1 - margin)), 2)
                if any(math.hypot(x - d.x, y - d.y) < rad + d.width / 2 + DOOR_KEEPOUT for d in doors):
                    continue
                if any(math.hypot(x - px, y - py) < rad + pr + CLUTTER_CLEARANCE for px, py, pr in placed):
                    continue
                placed.append((x, y, rad))
                if is_box:
                    boxes.append(Box(x, y, hx, hy, height, yaw, i))
                else:
                    cylinders.append(Cylinder(x, y, rad, height, i))
                break
    return boxes, cylinders


def _appearances(rng: np.random.Generator, n: int) -> tuple[Appearance, ...]:
    """Per-room looks with hues spread by the golden ratio so neighbouring rooms differ clearly."""
    hue0 = float(rng.random())
    looks = []
    for i in range(n):
        hue = (hue0 + i * 0.618034) % 1.0
        wall = _texture(rng, hue, sat=(0.25, 0.6), val=(0.6, 0.9), patterns=PATTERNS)
        floor = _texture(rng, (hue + 0.5) % 1.0, sat=(0.2, 0.5), val=(0.3, 0.6), patterns=("checker", "noise", "stripes", "grid"))
        clutter = _texture(rng, (hue + 0.25) % 1.0, sat=(0.5, 0.9), val=(0.4, 0.9), patterns=("plain", "noise", "stripes"))
        looks.append(Appearance(wall, floor, clutter))
    return tuple(looks)


def _texture(
    rng: np.random.Generator,
    hue: float,
    sat: tuple[float, float],
    val: tuple[float, float],
    patterns: tuple[str, ...],
) -> Texture:
    s, v = float(rng.uniform(*sat)), float(rng.uniform(*val))
    c1 = tuple(round(c, 3) for c in colorsys.hsv_to_rgb(hue, s, v))
    c2 = tuple(round(c, 3) for c in colorsys.hsv_to_rgb((hue + float(rng.uniform(-0.08, 0.08))) % 1.0, s, v * 0.6))
    pattern = patterns[int(rng.integers(len(patterns)))]
    return Texture(pattern, c1, c2, scale=int(rng.integers(3, 10)), seed=int(rng.integers(1 << 30)))  # type: ignore[arg-type]


def _subtract_intervals(lo: float, hi: float, gaps: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out, start = [], lo
    for a, b in sorted(gaps):
        if a > start:
            out.append((start, min(a, hi)))
        start = max(start, b)
    if start < hi:
        out.append((start, hi))
    return out
