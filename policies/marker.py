"""AprilTag baseline (``marker`` policy): the classical pipeline the DVDP paper argues against.

Detect the dock's tag with OpenCV's ``ArucoDetector`` (``DICT_APRILTAG_36h11``), get its
pose with ``solvePnP(SOLVEPNP_IPPE_SQUARE)`` from the colour intrinsics, optionally correct
the range with the aligned depth, turn it into the dock pose in ``base_link`` through
``T_base_camera``, filter it in the odometry frame (Nav2 opennav_docking style: exponential
position filter + quaternion slerp with one coefficient), and plan with VPG from it.

It fails honestly and says why (:class:`MarkerFailure`): no tag in view (``not_visible``),
tag seen too obliquely for a trustworthy pose (``too_foreshortened``), too far/small
(``too_far``), or a pose whose reprojection does not match the corners
(``bad_reprojection``).

Tag geometry contract with the scene (``dock_tag`` geom):
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from bridge.geometry import se2_compose, se2_inverse, wrap_angle_exact
from policies.expert.vpg import VpgParams, plan_vpg
from policies.registry import register_policy

log = logging.getLogger(__name__)

TAG_FAMILY = "tag36h11"
TAG_ID = 0
TAG_SIZE_M = 0.16
"""Side length of the tag's black square (the 8x8-module border-to-border area), metres."""
TAG_CENTER_HEIGHT_M = 0.25
"""Height of the tag centre above the ground, on the dock's front face, centred laterally."""
TAG_FACE_OFFSET_M = 0.0
"""How far the tag plane stands out of the dock mouth along the dock's x axis."""

__doc__ += f"""
* AprilTag 36h11, id {TAG_ID}, on the dock's front face, centred laterally;
* ``TAG_SIZE_M = {TAG_SIZE_M}`` (black square side), ``TAG_CENTER_HEIGHT_M = {TAG_CENTER_HEIGHT_M}``;
* tag frame: x to the viewer's right (= dock +y), y up (= dock +z), z out of the face (= dock +x).
"""

# Tag frame -> dock frame (rotation columns: tag x, y, z expressed in dock axes).
_R_DOCK_TAG = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def T_dock_tag() -> np.ndarray:
    """4x4 pose of the tag frame in the dock frame (from the geometry contract above)."""
    T = np.eye(4)
    T[:3, :3] = _R_DOCK_TAG
    T[:3, 3] = [TAG_FACE_OFFSET_M, 0.0, TAG_CENTER_HEIGHT_M]
    return T


class MarkerFailure(str, Enum):
    NOT_VISIBLE = "not_visible"
    TOO_FORESHORTENED = "too_foreshortened"
    TOO_FAR = "too_far"
    BAD_REPROJECTION = "bad_reprojection"


@dataclass(frozen=True)
class TagDetection:
    T_camera_tag: np.ndarray  # 4x4, tag frame in camera optical frame
    corners: np.ndarray  # (4, 2) px, ArUco order (TL, TR, BR, BL as printed)
    view_angle_rad: float  # angle between the tag normal and the ray to the tag centre
    side_px: float  # shortest side in pixels
    reprojection_px: float
    depth_refined: bool


@register_policy("marker", planner="policies.planners:MarkerPlanner")
@dataclass(frozen=True)
class MarkerConfig:
    """AprilTag baseline settings. ``filter_coef`` is Nav2's ``filter_coef`` (weight of a new
    measurement; Nav2's default 0.1); ``max_view_angle_deg`` is where IPPE's pose becomes
    ambiguous enough that we refuse it rather than dock on a wrong pose."""

    tag_id: int = TAG_ID
    tag_size_m: float = TAG_SIZE_M
    max_view_angle_deg: float = 60.0
    min_side_px: float = 12.0
    max_reprojection_px: float = 2.0
    use_depth: bool = True
    depth_min_valid_frac: float = 0.3
    filter_coef: float = 0.3
    filter_timeout_s: float = 1.0
    # Re-plan only on a real change of the filtered dock pose, and not more often than every
    # `replan_min_interval_s`: every re-plan restarts the plan's segments (turns included), and
    # a re-plan per frame kept the robot turning on the spot.
    replan_shift_m: float = 0.08
    replan_yaw_rad: float = math.radians(4.0)
    replan_min_interval_s: float = 2.0
    freeze_distance_m: float = 1.0
    standoff_m: float = 0.6
    step_m: float = 0.02
    step_rad: float = 0.1
    contact_offset_m: float = 0.35
    min_frames_to_plan: int = 3
    """Detections the filter must have fused since it (re)started before a plan is made from it."""
    view_margin: float = 0.1
    """Fraction of the image size inside the edges where the tag counts as "should be seen"."""


def _make_detector() -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    # AprilTag's own edge refinement: on rendered 40-px tags at 1.5 m, SUBPIX corners sit ~0.5 px
    # inside the square (range +2 cm), APRILTAG's are within 0.1 px (range error ~1 mm).
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    return cv2.aruco.ArucoDetector(dictionary, params)


def _object_points(size: float) -> np.ndarray:
    h = size / 2
    # SOLVEPNP_IPPE_SQUARE's required order, matching ArUco's corner order.
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)


class TagDetector:
    """Detect the tag and estimate ``T_camera_tag``; returns ``(detection | None, failure | None)``."""

    def __init__(self, config: MarkerConfig | None = None) -> None:
        self.config = config or MarkerConfig()
        self._det = _make_detector()

    def detect(
        self,
        rgb: np.ndarray,
        K: np.ndarray,
        D: np.ndarray | None = None,
        depth_m: np.ndarray | None = None,
    ) -> tuple[TagDetection | None, MarkerFailure | None]:
        cfg = self.config
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"TagDetector.detect: rgb must be HxWx3 uint8, got {rgb.shape} {rgb.dtype}")
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        D = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64).reshape(-1)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self._det.detectMarkers(gray)
        if ids is None or cfg.tag_id not in ids.reshape(-1):
            return None, MarkerFailure.NOT_VISIBLE
        c = corners[int(np.flatnonzero(ids.reshape(-1) == cfg.tag_id)[0])].reshape(4, 2).astype(np.float64)
        sides = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)
        if sides.min() < cfg.min_side_px:
            return None, MarkerFailure.TOO_FAR
        obj = _object_points(cfg.tag_size_m)
        # IPPE gives both solutions of the planar ambiguity (normal mirrored about the line of sight;
        # the wrong one is off by ~2x the view angle in yaw). Pick by the depth plane's normal when
        # depth is available, else by the lowest reprojection error.
        n_sol, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, c, K, D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if n_sol == 0:
            return None, MarkerFailure.BAD_REPROJECTION
        cands = []
        for rv, tv in zip(rvecs, tvecs, strict=True):
            Rk, _ = cv2.Rodrigues(rv)
            proj, _ = cv2.projectPoints(obj, rv, tv, K, D)
            cands.append(
                (Rk, tv.reshape(3), float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - c) ** 2, axis=1)))))
            )
        cands.sort(key=lambda k: k[2])
        n_depth = self._depth_normal(c, K, depth_m) if (cfg.use_depth and depth_m is not None) else None
        if n_depth is not None and len(cands) > 1:
            cands.sort(key=lambda k: -float(k[0][:, 2] @ n_depth))
        R, t, reproj = cands[0]
        if reproj > cfg.max_reprojection_px:
            return None, MarkerFailure.BAD_REPROJECTION
        normal = R[:, 2]  # tag z, out of the face, toward the camera
        view = math.acos(min(1.0, max(-1.0, float(-normal @ t) / float(np.linalg.norm(t)))))
        if view > math.radians(cfg.max_view_angle_deg):
            return None, MarkerFailure.TOO_FORESHORTENED
        refined = False
        if cfg.use_depth and depth_m is not None:
            t, refined = self._refine_depth(t, c, depth_m)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = t
        return TagDetection(T, c, view, float(sides.min()), reproj, refined), None

    def _depth_normal(self, corners: np.ndarray, K: np.ndarray, depth_m: np.ndarray) -> np.ndarray | None:
        """Unit normal (toward the camera) of a plane fitted to the depth inside the tag, or None."""
        centre = corners.mean(axis=0)
        inner = (centre + 0.8 * (corners - centre)).astype(np.int32)
        mask = np.zeros(depth_m.shape[:2], dtype=np.uint8)
        cv2.fillConvexPoly(mask, inner, 1)
        v, u = np.nonzero(mask)
        z = depth_m[v, u]
        ok = np.isfinite(z) & (z > 0.1)
        if ok.sum() < max(20, self.config.depth_min_valid_frac * len(z)):
            return None
        u, v, z = u[ok], v[ok], z[ok]
        X = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
        X -= X.mean(axis=0)
        n = np.linalg.svd(X, full_matrices=False)[2][-1]
        return -n if n[2] > 0 else n  # camera looks along +z: a face toward it has n_z < 0

    def _refine_depth(
        self, t: np.ndarray, corners: np.ndarray, depth_m: np.ndarray
    ) -> tuple[np.ndarray, bool]:
        """Scale the translation along its ray so the tag centre's z matches the median depth inside
        the tag (shrunk to 60 % to stay off the edges). Why: PnP range error grows with distance
        for a small tag; the D455's depth at 1-2 m is better than a few pixels of corner noise."""
        centre = corners.mean(axis=0)
        inner = (centre + 0.6 * (corners - centre)).astype(np.int32)
        mask = np.zeros(depth_m.shape[:2], dtype=np.uint8)
        cv2.fillConvexPoly(mask, inner, 1)
        vals = depth_m[mask.astype(bool)]
        good = vals[np.isfinite(vals) & (vals > 0.1)]
        if len(vals) == 0 or len(good) < self.config.depth_min_valid_frac * len(vals):
            return t, False
        z = float(np.median(good))
        if abs(z - t[2]) > 0.25 * t[2]:  # depth disagrees wildly (occluder, glare): keep PnP
            return t, False
        return t * (z / t[2]), True


def _quat_from_yaw(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def slerp(q0: np.ndarray, q1: np.ndarray, f: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (x, y, z, w) by fraction ``f``."""
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    d = float(q0 @ q1)
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + f * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(d)
    return (math.sin((1 - f) * th) * q0 + math.sin(f * th) * q1) / math.sin(th)


class PoseFilter:
    """Nav2 opennav_docking's pose filter, planar: position ``p += c (m - p)``, orientation slerp by ``c``.

    A measurement more than ``timeout_s`` after the last one restarts the filter (the old estimate
    is no longer comparable). Filter in a fixed frame (odom), never in the moving base_link.
    """

    def __init__(self, coef: float, timeout_s: float) -> None:
        if not 0.0 < coef <= 1.0:
            raise ValueError(f"PoseFilter: coef must be in (0, 1], got {coef!r}")
        self.coef = coef
        self.timeout_s = timeout_s
        self._t: float | None = None
        self._pos = np.zeros(2)
        self._q = _quat_from_yaw(0.0)
        self.count = 0
        """Measurements since the filter last (re)started."""

    def update(self, t: float, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        if self._t is None or t - self._t > self.timeout_s:
            self._pos = np.array(pose[:2], dtype=np.float64)
            self._q = _quat_from_yaw(pose[2])
            self.count = 0
        else:
            self._pos = self._pos + self.coef * (np.asarray(pose[:2]) - self._pos)
            self._q = slerp(self._q, _quat_from_yaw(pose[2]), self.coef)
        self._t = t
        self.count += 1
        return self.pose

    @property
    def pose(self) -> tuple[float, float, float]:
        yaw = 2.0 * math.atan2(self._q[2], self._q[3])
        return float(self._pos[0]), float(self._pos[1]), wrap_angle_exact(yaw)


def planar_pose(T: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of a 4x4 pose whose x axis is projected onto the ground plane."""
    return float(T[0, 3]), float(T[1, 3]), math.atan2(float(T[1, 0]), float(T[0, 0]))


def dock_pose_in_base(T_base_camera: np.ndarray, T_camera_tag: np.ndarray) -> tuple[float, float, float]:
    """Dock pose (x, y, yaw) in base_link from a tag detection."""
    T = np.asarray(T_base_camera) @ T_camera_tag @ np.linalg.inv(T_dock_tag())
    return planar_pose(T)


@dataclass
class MarkerStep:
    """What one frame produced: maybe a new plan (robot frame at this frame's odom pose), and why not."""

    plan_xy: np.ndarray | None
    plan_yaw: np.ndarray | None
    dock_pose_odom: tuple[float, float, float] | None
    visible: bool
    failure: str | None
    detection: TagDetection | None
    expected_in_view: bool = False
    """The held dock pose puts the tag inside the image, facing the camera within
    ``max_view_angle_deg``: only then is a missing detection evidence of a lost dock."""


class MarkerPolicy:
    """Detect -> filter in odom -> VPG plan; re-plans when the filtered pose moves, frozen near the dock.

    Pure: the node feeds it frames with the odometry pose at the frame's stamp.
    """

    def __init__(self, config: MarkerConfig | None = None) -> None:
        self.config = config or MarkerConfig()
        self.detector = TagDetector(self.config)
        self.filter = PoseFilter(self.config.filter_coef, self.config.filter_timeout_s)
        self._planned_for: tuple[float, float, float] | None = None
        self._dock_odom: tuple[float, float, float] | None = None
        self._planned_at: float | None = None

    def reset(self) -> None:
        self.filter = PoseFilter(self.config.filter_coef, self.config.filter_timeout_s)
        self._planned_for = None
        self._dock_odom = None
        self._planned_at = None

    def step(
        self,
        now: float,
        rgb: np.ndarray,
        K: np.ndarray,
        D: np.ndarray | None,
        T_base_camera: np.ndarray,
        odom_pose: tuple[float, float, float],
        depth_m: np.ndarray | None = None,
    ) -> MarkerStep:
        cfg = self.config
        det, fail = self.detector.detect(rgb, K, D, depth_m)
        if det is not None:
            dock_base = dock_pose_in_base(T_base_camera, det.T_camera_tag)
            self._dock_odom = self.filter.update(now, se2_compose(odom_pose, dock_base))
        if self._dock_odom is None:
            return MarkerStep(None, None, None, False, fail.value if fail else None, det)
        dock_base = se2_compose(se2_inverse(odom_pose), self._dock_odom)
        near = (
            math.hypot(dock_base[0], dock_base[1]) < cfg.freeze_distance_m and self._planned_for is not None
        )
        changed = self._planned_for is None or (
            math.hypot(self._dock_odom[0] - self._planned_for[0], self._dock_odom[1] - self._planned_for[1])
            > cfg.replan_shift_m
            or abs(wrap_angle_exact(self._dock_odom[2] - self._planned_for[2])) > cfg.replan_yaw_rad
        )
        expected = det is not None or self._tag_expected_in_view(dock_base, T_base_camera, K, rgb.shape)
        xy = yaw = None
        recent = self._planned_at is not None and now - self._planned_at < cfg.replan_min_interval_s
        # A (re)started filter holds one frame's pose: at an oblique view IPPE's wrong solution is
        # 10-15 deg off, and a plan from it is followed to the end (measured in depth_noise).
        settled = self.filter.count >= cfg.min_frames_to_plan
        if (
            det is not None
            and settled
            and changed
            and not near
            and not (recent and self._planned_for is not None)
        ):
            params = VpgParams(standoff_m=cfg.standoff_m, step_m=cfg.step_m, step_rad=cfg.step_rad)
            xy, yaw = plan_vpg((0.0, 0.0, 0.0), dock_base, cfg.contact_offset_m, params)
            self._planned_for = self._dock_odom
            self._planned_at = now
        return MarkerStep(
            xy, yaw, self._dock_odom, det is not None, fail.value if fail else None, det, expected
        )

    def _tag_expected_in_view(
        self,
        dock_base: tuple[float, float, float],
        T_base_camera: np.ndarray,
        K: np.ndarray,
        shape: tuple[int, ...],
    ) -> bool:
        """Would the tag, at the held dock pose, be inside the image (``view_margin`` of the
        width/height in from the edges) and face the camera within ``max_view_angle_deg``?

        While a plan turns the robot away from the dock (the first VPG turn from a wide start),
        the tag is out of view by design; a lost-dock timer must not run then.
        """
        cfg = self.config
        c, s = math.cos(dock_base[2]), math.sin(dock_base[2])
        tag_base = np.array(
            [
                dock_base[0] + c * TAG_FACE_OFFSET_M,
                dock_base[1] + s * TAG_FACE_OFFSET_M,
                TAG_CENTER_HEIGHT_M,
                1.0,
            ]
        )
        normal_base = np.array([c, s, 0.0])  # out of the dock face
        T_cam_base = np.linalg.inv(T_base_camera)
        p = (T_cam_base @ tag_base)[:3]
        if p[2] <= 0.05:
            return False
        n = T_cam_base[:3, :3] @ normal_base
        view = math.acos(min(1.0, max(-1.0, float(-n @ p) / float(np.linalg.norm(p)))))
        if view > math.radians(cfg.max_view_angle_deg):
            return False
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        u = K[0, 0] * p[0] / p[2] + K[0, 2]
        v = K[1, 1] * p[1] / p[2] + K[1, 2]
        h, w = shape[0], shape[1]
        mu, mv = cfg.view_margin * w, cfg.view_margin * h
        return bool(mu <= u <= w - mu and mv <= v <= h - mv)
