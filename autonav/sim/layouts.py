"""Small hand-made layouts with geometry simple enough to know the answers (tests, demos, debugging).

They show how to build a :class:`~autonav.sim.scene.SceneSpec` by hand: rooms, then walls from
:func:`~autonav.sim.scene.room_walls` so that door gaps and wall skins match generated scenes.
"""

from __future__ import annotations

from autonav.sim.scene import Box, Door, Room, SceneSpec, room_walls


def single_room(width: float = 6.0, depth: float = 6.0, **kw: object) -> SceneSpec:
    """One empty rectangular room [0, width] x [0, depth]; inner wall faces at 0.05 m from its edges."""
    room = Room(0.0, 0.0, width, depth)
    return SceneSpec(rooms=(room,), walls=tuple(room_walls(room, 0, ())), **kw)  # type: ignore[arg-type]


def two_rooms(door: bool = True, door_y: float = 3.0, door_width: float = 1.0) -> SceneSpec:
    """Two 3 x 4 m rooms side by side, split at x = 3 by a wall with one gap (or none)."""
    a, b = Room(0.0, 0.0, 3.0, 4.0), Room(3.0, 0.0, 6.0, 4.0)
    doors = (Door(3.0, door_y, door_width, "y", (0, 1)),) if door else ()
    walls = tuple(room_walls(a, 0, doors)) + tuple(room_walls(b, 1, doors))
    return SceneSpec(rooms=(a, b), walls=walls, doors=doors)


def room_with_box(box: Box, width: float = 6.0, depth: float = 6.0) -> SceneSpec:
    """One room with a single box obstacle."""
    room = Room(0.0, 0.0, width, depth)
    return SceneSpec(rooms=(room,), walls=tuple(room_walls(room, 0, ())), boxes=(box,))
