"""The final approach of a predicted path, straightened onto the path's own predicted end heading.

DVDP predicts positions and orientations with two decoders. On the 2,000 eval samples (mirror
averaged) the orientation decoder's final heading is off the true docked heading by 1.0 deg on
average, while the direction of the last 30 cm of the predicted *positions* is off by 5.8 deg (p90
12 deg, worst 65 deg): a few millimetres of scatter between neighbouring points of a 32-point path turn
into degrees of direction. The controller drives the positions and arrives with their direction,
so a plan whose end heading is right still meets the dock at an angle, slides along the housing
and misses a plate.

Every expert label ends with a straight approach along the dock axis (VPG's last step, from the
virtual docking point 0.6 m out), so the shape to restore is known: :func:`straighten_final_approach`
moves the path's last ``straight_m`` (by arc length) onto the line through the predicted end
position along the predicted end heading, and blends the ``blend_m`` before it from the network's
points to that line. The end pose, the start and everything farther than ``straight_m +
blend_m`` from the end stay as predicted; a path that already ends straight on its own heading
for that long is returned unchanged: the defaults (0.35 + 0.25 m) fit inside the expert's 0.6 m
final straight, so every expert path is a fixed point.
"""

from __future__ import annotations

import numpy as np


def straighten_final_approach(
    xy: np.ndarray, yaw: np.ndarray, straight_m: float = 0.35, blend_m: float = 0.25
) -> tuple[np.ndarray, np.ndarray]:
    """``xy`` (L, 2) and ``yaw`` (L,) of a path (robot frame; ``xy[0]`` the start) -> the same
    path with its final approach on the line of its end pose (module docstring).

    Arc length is measured along the given points; a point ``s`` metres before the end goes to
    ``end - s * (cos, sin)(yaw_end)`` with weight 1 within ``straight_m``, falling smoothly to 0
    over ``blend_m`` before that; its heading is blended the same way (on the unit circle). The
    start point never moves. ``straight_m = 0`` returns copies of the inputs.
    """
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or yaw.shape != (len(xy),):
        raise ValueError(
            f"straighten_final_approach: need xy (L, 2) and yaw (L,), got {xy.shape}, {yaw.shape}"
        )
    if not straight_m >= 0 or not blend_m >= 0:
        raise ValueError(
            f"straighten_final_approach: straight_m and blend_m must be >= 0, got {straight_m}, {blend_m}"
        )
    if straight_m == 0 or len(xy) < 2:
        return xy.copy(), yaw.copy()
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)  # (L-1,)
    to_end = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])  # (L,) arc length to the end
    if blend_m > 0:
        u = np.clip((straight_m + blend_m - to_end) / blend_m, 0.0, 1.0)
        weight = u * u * (3.0 - 2.0 * u)  # smoothstep: no kink where the blend begins or ends
    else:
        weight = (to_end <= straight_m).astype(np.float64)
    weight[0] = 0.0  # the path starts at the robot
    heading = np.array([np.cos(yaw[-1]), np.sin(yaw[-1])])
    on_line = xy[-1] - to_end[:, None] * heading  # (L, 2)
    out_xy = xy + weight[:, None] * (on_line - xy)
    c = (1.0 - weight) * np.cos(yaw) + weight * heading[0]
    s = (1.0 - weight) * np.sin(yaw) + weight * heading[1]
    out_yaw = np.where(weight > 0, np.arctan2(s, c), yaw)
    return out_xy, out_yaw
