"""Virtual Point Guidance (VPG): the rule-based docking expert of the DVDP paper (its Fig. 5).

From the robot's pose and the dock's pose the planner defines two waypoints:

* the **Real Docking Point** (RDP): where ``base_link`` stands when the charging contacts
  touch, ``contact_offset_m`` in front of the dock mouth along the dock's x axis, robot yaw
  = dock yaw + pi (facing the dock);
* the **Virtual Docking Point** (VDP): a standoff ``d`` further out along the same axis.

The plan is the paper's four steps: (1) rotate in place to face the VDP, (2) drive straight
to it, (3) rotate in place to the docking heading, (4) drive straight to the RDP.

Sampling (why it is done this way): the paper records the executed poses "at a fixed
frequency". A robot that translates at a nominal speed ``v`` and rotates at a nominal rate
``w`` and is sampled every ``dt`` moves ``v*dt`` metres per sample on straight segments and
``w*dt`` radians per sample in rotations. :class:`VpgParams` therefore fixes the spacing in
metres (``step_m``) and in radians (``step_rad``) directly; an in-place rotation becomes
several poses at one position with different headings, so it survives in the path (a pure
arc-length sampling would collapse it to a single point). :func:`resample_path` turns such a
path into a fixed number of poses with a combined metric that keeps rotations too.

All poses are planar ``(x, y, yaw)``; the output is expressed in the robot's ``base_link``
frame at planning time, which is the form DVDP predicts and ``scout/dock/plan`` carries.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from bridge.geometry import Pose2, poses_to_frame, wrap_angle
from policies.registry import register_policy

log = logging.getLogger(__name__)


def _check_pose(name: str, pose) -> np.ndarray:
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"plan_vpg: {name} must be a finite (x, y, yaw) triple, got {pose!r}")
    return p


@dataclass(frozen=True)
class VpgParams:
    """VPG geometry and sampling.

    ``standoff_m`` is the paper's ``d`` (distance from the Real to the Virtual Docking Point).
    ``step_m`` / ``step_rad`` are the pose spacing on straight segments / in rotations; their
    ratio is the nominal ``v / w`` of a fixed-rate recording (defaults: 0.2 m/s and
    1.0 rad/s recorded at 10 Hz). Rotations smaller than ``min_rotation_rad`` and segments
    shorter than ``min_segment_m`` are skipped (a robot already facing the VDP does not turn).
    """

    standoff_m: float = 0.6
    step_m: float = 0.02
    step_rad: float = 0.1
    min_rotation_rad: float = 1e-3
    min_segment_m: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("standoff_m", "step_m", "step_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VpgParams.{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class VpgWaypoints:
    """The two docking points in the world frame (for reports, tests and visualisation)."""

    real_xy: np.ndarray
    virtual_xy: np.ndarray
    docked_yaw: float


def docked_pose(dock_pose_world: Pose2, contact_offset_m: float) -> Pose2:
    """The pose of ``base_link`` when docked: ``contact_offset_m`` out of the dock mouth, facing it."""
    dx, dy, dth = _check_pose("dock_pose_world", dock_pose_world)
    return (
        dx + contact_offset_m * math.cos(dth),
        dy + contact_offset_m * math.sin(dth),
        float(wrap_angle(dth + math.pi)),
    )


def vpg_waypoints(dock_pose_world: Pose2, contact_offset_m: float, params: VpgParams) -> VpgWaypoints:
    """Real and Virtual Docking Points for a dock pose (world frame)."""
    dx, dy, dth = _check_pose("dock_pose_world", dock_pose_world)
    axis = np.array([math.cos(dth), math.sin(dth)])
    base = np.array([dx, dy])
    return VpgWaypoints(
        real_xy=base + contact_offset_m * axis,
        virtual_xy=base + (contact_offset_m + params.standoff_m) * axis,
        docked_yaw=float(wrap_angle(dth + math.pi)),
    )


def _rotation(xy: np.ndarray, yaw0: float, yaw1: float, params: VpgParams) -> tuple[np.ndarray, np.ndarray]:
    delta = float(wrap_angle(yaw1 - yaw0))
    if abs(delta) < params.min_rotation_rad:
        return np.zeros((0, 2)), np.zeros(0)
    n = max(1, math.ceil(abs(delta) / params.step_rad - 1e-9))
    yaws = yaw0 + delta * np.arange(1, n + 1) / n
    return np.repeat(xy[None, :], n, axis=0), yaws


def _straight(p0: np.ndarray, p1: np.ndarray, yaw: float, params: VpgParams) -> tuple[np.ndarray, np.ndarray]:
    length = float(np.linalg.norm(p1 - p0))
    if length < params.min_segment_m:
        return np.zeros((0, 2)), np.zeros(0)
    n = max(1, math.ceil(length / params.step_m - 1e-9))
    f = np.arange(1, n + 1)[:, None] / n
    return p0[None, :] + f * (p1 - p0)[None, :], np.full(n, yaw)


def plan_vpg(
    robot_pose_world: Pose2,
    dock_pose_world: Pose2,
    contact_offset_m: float,
    params: VpgParams | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Plan the four-step VPG path; returns ``(xy (L,2), yaw (L,))`` in the robot frame at planning time.

    The first pose is the robot itself ``(0, 0, 0)``; the last is exactly the docked pose
    (see :func:`docked_pose`). Headings on straight segments are the segment's direction,
    so the heading sequence only changes inside the in-place rotations. Yaws are wrapped to
    (-pi, pi]; unwrap them (``np.unwrap``) before checking continuity.
    """
    params = params or VpgParams()
    robot = _check_pose("robot_pose_world", robot_pose_world)
    if not math.isfinite(contact_offset_m) or contact_offset_m < 0:
        raise ValueError(f"plan_vpg: contact_offset_m must be finite and >= 0, got {contact_offset_m!r}")
    wp = vpg_waypoints(dock_pose_world, contact_offset_m, params)
    p0 = robot[:2].copy()
    yaw = float(robot[2])
    xs: list[np.ndarray] = [p0[None, :]]
    ys: list[np.ndarray] = [np.array([yaw])]

    to_vdp = wp.virtual_xy - p0
    if float(np.linalg.norm(to_vdp)) >= params.min_segment_m:
        face = math.atan2(to_vdp[1], to_vdp[0])
        for seg in (_rotation(p0, yaw, face, params), _straight(p0, wp.virtual_xy, face, params)):
            xs.append(seg[0])
            ys.append(seg[1])
        yaw = face
    p1 = wp.virtual_xy
    for seg in (_rotation(p1, yaw, wp.docked_yaw, params), _straight(p1, wp.real_xy, wp.docked_yaw, params)):
        xs.append(seg[0])
        ys.append(seg[1])

    xy_w = np.concatenate(xs, axis=0)
    yaw_w = np.concatenate(ys)
    # Snap the last pose onto the docked pose exactly (no accumulated rounding).
    xy_w[-1] = wp.real_xy
    yaw_w[-1] = wp.docked_yaw
    xy_r, yaw_r = poses_to_frame(tuple(robot), xy_w, yaw_w)
    log.debug("VPG plan: %d poses, VDP %s, RDP %s", len(yaw_r), wp.virtual_xy, wp.real_xy)
    return xy_r, np.asarray(yaw_r, dtype=np.float64)


def resample_path(
    xy: np.ndarray, yaw: np.ndarray, n: int, meters_per_rad: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """Resample a path to ``n`` poses, uniformly in ``ds = |dxy| + meters_per_rad * |dyaw|``.

    Why this metric: plain arc length gives an in-place rotation zero length, so it would be
    lost; counting a radian as ``meters_per_rad`` metres keeps rotations as several poses at one
    position, as the dataset's ``path_xy``/``path_yaw`` fields require.
    """
    xy = np.asarray(xy, dtype=np.float64)
    yaw_u = np.unwrap(np.asarray(yaw, dtype=np.float64))
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) != len(yaw_u) or len(xy) < 1:
        raise ValueError(f"resample_path: need xy (L,2) and yaw (L,), got {xy.shape} and {yaw_u.shape}")
    if n < 2:
        raise ValueError(f"resample_path: n must be >= 2, got {n}")
    ds = np.linalg.norm(np.diff(xy, axis=0), axis=1) + meters_per_rad * np.abs(np.diff(yaw_u))
    s = np.concatenate([[0.0], np.cumsum(ds)])
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, axis=0), np.full(n, float(wrap_angle(yaw_u[0])))
    t = np.linspace(0.0, s[-1], n)
    out_xy = np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)
    return out_xy, np.asarray(wrap_angle(np.interp(t, s, yaw_u)))


@register_policy(
    "expert",
    planner="policies.planners:ExpertPlanner",
    reads_oracle=True,
    # A learned policy's scenario can be re-run with --policy expert: its ckpt is ignored.
    ignored_args={"ckpt"},
)
@dataclass(frozen=True)
class ExpertConfig:
    """The privileged VPG expert: plans from the true robot and dock poses (simulation only).

    The privileged poses must arrive on exactly one named channel
    (:data:`PRIVILEGED_POSES_CHANNEL`), which nothing else reads, so the leak is explicit.
    """

    standoff_m: float = 0.6
    step_m: float = 0.02
    step_rad: float = 0.1
    contact_offset_m: float = 0.35

    def vpg_params(self) -> VpgParams:
        return VpgParams(standoff_m=self.standoff_m, step_m=self.step_m, step_rad=self.step_rad)


PRIVILEGED_POSES_CHANNEL = "expert_privileged_poses"
"""Name of the one channel through which the simulated expert receives true poses."""
