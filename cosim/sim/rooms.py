"""Room sizes per scene type: what a scenario's start may ask, known without building a scene.

Kept apart from :mod:`cosim.sim.scenes` (MuJoCo, OpenCV) so that ``cosim scenario validate`` can
check a start distance on a machine with neither.
"""

from __future__ import annotations

import math

#: scene -> the ranges its room's length (x) and width (y) are drawn from, metres
ROOM_SIZE: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "bedroom": ((4.0, 5.0), (3.5, 4.5)),
    "living_room": ((5.5, 7.0), (4.5, 6.0)),
    "dining_room": ((4.5, 6.0), (4.0, 5.0)),
    "study": ((4.0, 4.8), (3.6, 4.2)),
    "balcony": ((5.0, 6.5), (2.6, 3.0)),
    "yard": ((10.0, 12.0), (9.0, 11.0)),
    "empty": ((14.0, 14.0), (14.0, 14.0)),
}


def max_start_distance_m(scene: str) -> float:
    """The farthest any start can be from the dock in a room of this scene type: the diagonal of
    its largest room (the dock stands at a wall). A scenario asking for more is refused."""
    (_, lx), (_, ly) = ROOM_SIZE[scene]
    return math.hypot(lx, ly)
