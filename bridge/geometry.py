"""Planar geometry shared by the robot side and the simulation: angle wrapping and SE(2) poses.

A pose is ``(x, y, yaw)``: position in metres, heading in radians, of a frame in its parent.
Every transform names its frame argument first and the thing it moves second, the order of
the matrix product it stands for (``frame^-1 @ pose``, ``a @ b``).

Angle wrapping comes in four variants because the code that uses them produces golden logs and
trajectories that must not move by an ulp. They differ on the boundary and in their rounding:

- :func:`wrap_angle`: (-pi, pi]; ``a + pi`` rounded once, boundary moved to +pi. Arrays or
  scalars; the canonical one.
- :func:`wrap_angle_lo`: [-pi, pi]; the same formula without the boundary fix-up (pi gives -pi).
- :func:`wrap_angle_exact`: [-pi, pi]; IEEE remainder, no rounding: an in-range angle comes back
  unchanged. Scalars.
- :func:`wrap_angle_atan2`: [-pi, pi]; through ``sin``/``cos``, within an ulp or two of the
  input. Scalars; the simulation's pose arithmetic.

New code should use :func:`wrap_angle` for arrays and :func:`wrap_angle_exact` for scalars.

Only ``math`` and ``numpy``: ``policies/`` and ``cosim/`` both import this module.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

Pose2 = tuple[float, float, float]

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------------
# Angles
# --------------------------------------------------------------------------------------------


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (or array of angles) to (-pi, pi]; a scalar comes back as a ``float``."""
    w = np.mod(np.asarray(a, dtype=np.float64) + math.pi, TWO_PI) - math.pi
    # ``r - pi`` with ``r >= 0`` is never below -pi, so this only moves the boundary to +pi.
    w = np.where(w <= -math.pi, w + TWO_PI, w)
    return float(w) if np.ndim(w) == 0 else w


def wrap_angle_lo(a: float | np.ndarray) -> np.floating | np.ndarray:
    """Wrap to [-pi, pi] as ``(a + pi) % 2 pi - pi``: no boundary fix-up.

    An odd multiple of pi (``pi`` itself included) gives -pi; an angle a hair below -pi, whose
    ``a + pi`` rounds to just under a multiple of 2 pi, gives +pi. The DWA tracker's rotate law
    takes the sign of this result, so it keeps exactly this formula. Returns a numpy scalar or
    array of the input's dtype.
    """
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def wrap_angle_exact(a: float) -> float:
    """Wrap a scalar to [-pi, pi] with the IEEE remainder (``math.remainder(a, 2 pi)``).

    Exact: no rounding, so an angle already in (-pi, pi) comes back unchanged.
    """
    return math.remainder(a, TWO_PI)


def wrap_angle_atan2(a: float) -> float:
    """Wrap a scalar to [-pi, pi] as ``atan2(sin a, cos a)``: the simulation's pose arithmetic."""
    return math.atan2(math.sin(a), math.cos(a))


# --------------------------------------------------------------------------------------------
# SE(2) poses (scalars)
# --------------------------------------------------------------------------------------------


def se2_compose(
    a: Sequence[float], b: Sequence[float], wrap: Callable[[float], float] = wrap_angle_exact
) -> Pose2:
    """``a @ b``: pose ``b``, given in frame ``a``, expressed in ``a``'s parent; yaw wrapped by ``wrap``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2]))


def se2_inverse(a: Sequence[float]) -> Pose2:
    """``a^-1``: the parent frame's pose in frame ``a`` (yaw ``-a[2]``, not wrapped)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def se2_relative(
    frame: Sequence[float], pose: Sequence[float], wrap: Callable[[float], float] = wrap_angle_exact
) -> Pose2:
    """``frame^-1 @ pose``: ``pose`` (in the common parent) expressed in ``frame``.

    Both arguments are poses in the same parent frame; the frame comes first. Computed from the
    difference ``pose - frame`` (not through :func:`se2_inverse`), which rounds differently.
    """
    dx, dy = pose[0] - frame[0], pose[1] - frame[1]
    c, s = math.cos(frame[2]), math.sin(frame[2])
    return (c * dx + s * dy, -s * dx + c * dy, wrap(pose[2] - frame[2]))


# --------------------------------------------------------------------------------------------
# SE(2) on arrays of points and poses
# --------------------------------------------------------------------------------------------


def points_to_frame(frame: Sequence[float], xy: np.ndarray) -> np.ndarray:
    """Points ``xy`` (N, 2) given in the parent, expressed in ``frame`` (float64, (N, 2))."""
    fx, fy, fth = (float(v) for v in frame)
    c, s = math.cos(fth), math.sin(fth)
    d = np.asarray(xy, dtype=np.float64) - np.array([fx, fy])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def points_from_frame(frame: Sequence[float], xy: np.ndarray) -> np.ndarray:
    """Inverse of :func:`points_to_frame`: points given in ``frame`` -> the parent (float64, (N, 2))."""
    fx, fy, fth = (float(v) for v in frame)
    c, s = math.cos(fth), math.sin(fth)
    p = np.asarray(xy, dtype=np.float64)
    return np.stack([fx + c * p[:, 0] - s * p[:, 1], fy + s * p[:, 0] + c * p[:, 1]], axis=1)


def poses_to_frame(frame: Sequence[float], xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(xy (N, 2), yaw (N,))`` given in the parent, expressed in ``frame``; yaw in (-pi, pi]."""
    fth = float(frame[2])
    return points_to_frame(frame, xy), wrap_angle(np.asarray(yaw, dtype=np.float64) - fth)


def poses_from_frame(
    frame: Sequence[float], xy: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`poses_to_frame`: poses given in ``frame`` -> the parent; yaw in (-pi, pi]."""
    fth = float(frame[2])
    return points_from_frame(frame, xy), wrap_angle(np.asarray(yaw, dtype=np.float64) + fth)


__all__ = [
    "Pose2",
    "TWO_PI",
    "wrap_angle",
    "wrap_angle_lo",
    "wrap_angle_exact",
    "wrap_angle_atan2",
    "se2_compose",
    "se2_inverse",
    "se2_relative",
    "points_to_frame",
    "points_from_frame",
    "poses_to_frame",
    "poses_from_frame",
]
