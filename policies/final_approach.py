"""The final approach of a predicted path: straightened onto its own predicted end heading, and
staged when it would still turn while it is driven on odometry alone.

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


#: A path counts as straight over its final stretch when its heading turns, in all, by no more than
#: this there (stage_off_axis_approach). A staging detour costs two turns in place and, from close
#: to the dock, a drive away from it; below 25 deg of turn the slip it saves is a centimetre or two.
STRAIGHT_TURN_RAD = np.radians(25.0)


def stage_off_axis_approach(
    xy: np.ndarray, yaw: np.ndarray, staging_m: float = 1.8, straight_m: float = 1.3
) -> tuple[np.ndarray, np.ndarray, bool]:
    """A path that still turns within its last ``straight_m`` -> a staged one: turn in place
    towards the staging pose ``staging_m`` in front of the path's end along its end heading, drive
    straight there, turn in place onto the end heading, drive straight to the end.

    Why: a plan is driven out on odometry once it ends closer than the receding horizon's limit
    (``replan_min_remaining_m``), and a skid-steer base slips sideways in every curve, which its
    wheels cannot see (centimetres over a 30 deg turn), while a straight line costs nothing. From a
    start beside the dock axis the network's path curves onto the axis in its last metre; staged,
    the curve becomes two turns in place away from the dock, and the last ``staging_m`` are a
    straight line, re-planned from a frame that faces the dock as every training frame does. This
    is Nav2's docking server's staging pose, placed by the policy's own prediction.

    ``xy`` (L, 2), ``yaw`` (L,) in the robot frame, ``xy[0]`` the robot. Returns the (possibly
    new) path and whether it was staged; a path straight over its last ``straight_m`` (its heading
    turning by no more than :data:`STRAIGHT_TURN_RAD` in all, the robot's own heading at the start
    included), or ``staging_m = 0`` or ``straight_m = 0`` (nothing driven on odometry alone), comes
    back unchanged. The staging pose may lie behind the robot: from beside the dock, too close to
    curve onto its axis, the robot first drives away from it.
    """
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or yaw.shape != (len(xy),) or len(xy) < 2:
        raise ValueError(
            f"stage_off_axis_approach: need xy (L>=2, 2) and yaw (L,), got {xy.shape}, {yaw.shape}"
        )
    if not staging_m >= 0 or not straight_m >= 0:
        raise ValueError(
            f"stage_off_axis_approach: staging_m and straight_m must be >= 0, got {staging_m}, {straight_m}"
        )
    if staging_m == 0 or straight_m == 0 or turning_near_end(xy, yaw, straight_m) <= STRAIGHT_TURN_RAD:
        return xy, yaw, False
    end, heading = xy[-1], float(yaw[-1])
    stage = np.array(staging_pose(xy, yaw, staging_m)[:2])
    poses: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)]
    if float(np.linalg.norm(stage)) >= 0.2:  # else the robot is at the staging pose: just turn
        toward = float(np.arctan2(stage[1], stage[0]))
        poses.append((0.0, 0.0, toward))
        poses += [(*p, toward) for p in _line(np.zeros(2), stage)]
        corner = stage
    else:
        corner = np.zeros(2)
    poses.append((float(corner[0]), float(corner[1]), heading))
    poses += [(*p, heading) for p in _line(corner, end)]
    out = np.array(poses, dtype=np.float64)
    return out[:, :2].copy(), out[:, 2].copy(), True


def staging_pose(xy: np.ndarray, yaw: np.ndarray, staging_m: float) -> tuple[float, float, float]:
    """The pose ``staging_m`` in front of the path's end on its end heading's axis, facing along it."""
    heading = float(yaw[-1])
    return (
        float(xy[-1][0] - staging_m * np.cos(heading)),
        float(xy[-1][1] - staging_m * np.sin(heading)),
        heading,
    )


def turning_near_end(xy: np.ndarray, yaw: np.ndarray, straight_m: float) -> float:
    """How much the path's heading turns, in all (radians), over its last ``straight_m`` of arc
    length (all of it when shorter): the sum of the absolute heading steps from the pose at
    ``straight_m`` before the end (interpolated) to the end."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    to_end = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])  # decreasing to 0
    steps = np.angle(np.exp(1j * np.diff(yaw)))  # (L-1,) heading change from point i to i+1
    if to_end[0] <= straight_m:
        return float(np.abs(steps).sum())
    k = int(np.flatnonzero(to_end > straight_m)[-1])  # the last point farther out: step k is cut
    cut = (straight_m - to_end[k + 1]) / max(to_end[k] - to_end[k + 1], 1e-12)
    return float(abs(steps[k]) * cut + np.abs(steps[k + 1 :]).sum())


def _line(a: np.ndarray, b: np.ndarray, step_m: float = 0.05) -> list[tuple[float, float]]:
    """Points from ``a`` (excluded) to ``b`` (included), at most ``step_m`` apart."""
    n = max(1, int(np.ceil(float(np.linalg.norm(b - a)) / step_m)))
    return [tuple(a + (b - a) * (i / n)) for i in range(1, n + 1)]
