"""A calibration check that can fail: the dock as the camera sees it against the dock as the LiDAR does.

With the dock in view of both, the camera's plates detector (:mod:`policies.dock_sighting`, through
the camera extrinsic ``T_base_camera``) and the LiDAR (through its mount) must put the dock face in
one place of ``base_link``. The plates sit at the middle of the face, so the face's LiDAR points near
where the camera says the plates are, the nearest surface there (the wall behind the dock is
``DOCK_DEPTH`` farther), give the LiDAR's answer: their mean bearing and range. A wrong camera
extrinsic, or a LiDAR mount off by as much, moves one answer and not the other: past
``bearing_tol_deg`` or ``range_tol_m`` the check fails. ``cosim robot calibrate`` runs it on the
robot's topics (exit 0 agree, 1 disagree or the dock not in view of both, 2 bad input).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FACE_Z_M = (0.10, 0.42)  # heights of the dock face the LiDAR points are taken from (below its top)
WINDOW_DEG = 15.0  # around the camera's bearing
WINDOW_M = 0.4  # around the camera's range
NEAREST_M = 0.05  # the face: points within this of the nearest in the window
MIN_POINTS = 8


@dataclass(frozen=True)
class CalibrationCheck:
    """``ok`` None: not judged (the dock not in view of both); ``detail`` says why, or the figures."""

    ok: bool | None
    detail: str
    camera: tuple[float, float] | None = None  # (range m, bearing deg) of the plates
    lidar: tuple[float, float] | None = None  # (range m, bearing deg) of the face


def camera_lidar_agreement(
    rgb: np.ndarray,
    depth_m: np.ndarray | None,
    K: np.ndarray,
    T_base_camera: np.ndarray,
    lidar_xyz_base: np.ndarray,
    bearing_tol_deg: float = 2.0,
    range_tol_m: float = 0.10,
) -> CalibrationCheck:
    """Compare the two sensors' dock (module docstring); ``lidar_xyz_base``: (N, 3) in ``base_link``."""
    from policies.dock_sighting import DockSightingDetector, default_sighting_config

    seen = DockSightingDetector(default_sighting_config()).detect(rgb, depth_m, K, T_base_camera)
    if not seen.visible or seen.range_m is None or seen.bearing_rad is None:
        return CalibrationCheck(None, "the camera does not see the dock's plates: nothing to compare")
    cam = (float(seen.range_m), math.degrees(seen.bearing_rad))
    pts = np.asarray(lidar_xyz_base, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    z_ok = (pts[:, 2] >= FACE_Z_M[0]) & (pts[:, 2] <= FACE_Z_M[1])
    rng = np.hypot(pts[:, 0], pts[:, 1])
    bearing = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    near = z_ok & (np.abs(bearing - cam[1]) <= WINDOW_DEG) & (np.abs(rng - cam[0]) <= WINDOW_M)
    if near.sum() < MIN_POINTS:
        return CalibrationCheck(
            False,
            f"the camera sees the dock at {cam[0]:.2f} m, {cam[1]:+.1f} deg, but the LiDAR has "
            f"{int(near.sum())} points there (extrinsic far off, or the LiDAR blocked)",
            camera=cam,
        )
    face = near & (rng <= rng[near].min() + NEAREST_M)
    fx, fy = pts[face, 0].mean(), pts[face, 1].mean()
    lid = (float(math.hypot(fx, fy)), math.degrees(math.atan2(fy, fx)))
    d_bearing = (cam[1] - lid[1] + 180.0) % 360.0 - 180.0
    d_range = cam[0] - lid[0]
    ok = abs(d_bearing) <= bearing_tol_deg and abs(d_range) <= range_tol_m
    detail = (
        f"camera {cam[0]:.2f} m {cam[1]:+.1f} deg, LiDAR {lid[0]:.2f} m {lid[1]:+.1f} deg: "
        f"{d_bearing:+.1f} deg (limit {bearing_tol_deg:g}), {d_range:+.3f} m (limit {range_tol_m:g})"
    )
    return CalibrationCheck(ok, detail, camera=cam, lidar=lid)
