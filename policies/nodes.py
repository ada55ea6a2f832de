"""The robot-side processes: the policy node (any registered policy) and the controller.

These run unchanged against the simulation or the real SCOUT Mini: they read only robot
topics (camera, LiDAR, IMU, wheel odometry, docking requests) and never ``sim/**``. The
one exception is explicit: the ``expert`` policy reads the privileged dock pose on
``oracle/dock_pose`` (see :data:`policies.expert.vpg.PRIVILEGED_POSES_CHANNEL`); in the
real world that channel would be a motion-capture system or does not exist.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from collections import deque
from typing import Any, ClassVar

import numpy as np

from bridge import messages as msgs
from bridge.geometry import se2_relative
from bridge.node import Input, Node, NodeIO, Output

log = logging.getLogger(__name__)

ORACLE_TOPIC = "oracle/dock_pose"
CAMERA_TOPICS = {
    "color": "camera/color/image_raw",
    "info": "camera/color/camera_info",
    "depth": "camera/aligned_depth_to_color/image_raw",
}
DEFAULT_CONTACT_OFFSET_M = 0.326  # base_link -> dock mouth when docked (robot + dock geometry)


def default_T_base_camera() -> list[list[float]]:
    """D455 optical frame -> base_link when no extrinsic is given: the robot description's
    (robots/scout_mini/params.yaml), the same numbers the simulated camera is mounted with."""
    from robots.scout_mini import T_base_camera

    return T_base_camera()


def _pose_at(history: deque, t: float) -> tuple[float, float, float] | None:
    """Odometry pose nearest to time ``t`` from a (t, pose) history."""
    if not history:
        return None
    best = min(history, key=lambda item: abs(item[0] - t))
    return best[1]


class PolicyNode(Node):
    """Plans the docking path on a start request and publishes it on ``dock/plan``.

    What it plans with is the registered policy's planner (:mod:`policies.registry`,
    :mod:`policies.planners`); the node reads the oracle or the camera as the registration says.
    """

    name = "policy"
    period_s = 0.04
    outputs: ClassVar[list[Output]] = [
        Output("dock/plan", msgs.PATH),
        Output("dock/policy_event", msgs.STRING),
    ]

    def __init__(
        self,
        policy: str = "expert",
        contact_offset_m: float = DEFAULT_CONTACT_OFFSET_M,
        T_base_camera: list[list[float]] | None = None,
        policy_args: dict[str, Any] | None = None,
        replan_period_s: float = 1.0,
        heartbeat_period_s: float | None = None,
    ):
        from policies.registry import get_policy_spec, list_policies

        self.replan_period_s = float(replan_period_s)
        if heartbeat_period_s is not None and not float(heartbeat_period_s) > 0:
            raise ValueError(f"PolicyNode: heartbeat_period_s={heartbeat_period_s!r} must be positive")
        # While a docking request runs, say "alive" on dock/policy_event at least this often, so the
        # controller can stop when the policy dies or hangs (ControllerNode(policy_timeout_s=...)).
        self.heartbeat_period_s = None if heartbeat_period_s is None else float(heartbeat_period_s)
        self._last_event_t = -math.inf
        self._last_replan = -math.inf
        if policy not in list_policies():
            raise ValueError(f"unknown policy {policy!r}; registered: {list_policies()}")
        self.policy = policy
        self.spec = get_policy_spec(policy)
        self.contact_offset_m = float(contact_offset_m)
        self.T_base_camera = np.asarray(T_base_camera or default_T_base_camera(), dtype=np.float64)
        self.inputs = [  # type: ignore[misc]
            Input("dock/start", msgs.DOCK_COMMAND, queue_size=4),
            Input("dock/status", msgs.DOCK_STATUS, staleness_s=1.0),
            Input("odometry/filtered", msgs.ODOMETRY, staleness_s=0.5, queue_size=64),
        ]
        if self.spec.reads_oracle:
            self.inputs.append(Input(ORACLE_TOPIC, msgs.POSE_STAMPED, staleness_s=0.5))
        else:
            self.inputs += [
                Input(CAMERA_TOPICS["color"], msgs.IMAGE, staleness_s=0.5, queue_size=1),
                Input(CAMERA_TOPICS["info"], msgs.CAMERA_INFO, staleness_s=1.0, queue_size=1),
                Input(CAMERA_TOPICS["depth"], msgs.IMAGE, staleness_s=0.5, queue_size=1),
            ]
        self.config = self.spec.config(policy_args, contact_offset_m=self.contact_offset_m)
        self.planner = self.spec.make_planner(self, self.config)
        self.request_id: int | None = None
        self.planned_for_request: tuple[int, int] | None = None
        self.odom_history: deque = deque(maxlen=200)
        self.request_t = -math.inf  # when the current docking request arrived
        self.plan_count = 0

    def event(self, io: NodeIO, **info: Any) -> None:
        """Publish ``info`` as JSON on ``dock/policy_event``."""
        io.publish("dock/policy_event", msgs.string(json.dumps(info)))
        self._last_event_t = io.now

    def _heartbeat(self, io: NodeIO) -> None:
        if (
            self.heartbeat_period_s is not None
            and io.now - self._last_event_t >= self.heartbeat_period_s - 1e-9
        ):
            self.event(io, alive=True)

    def step(self, io: NodeIO) -> None:
        for od in io.take("odometry/filtered"):
            x, y, yaw, _, _ = msgs.odometry_to_tuple(od)
            self.odom_history.append((msgs.stamp_s(od.header), (x, y, yaw)))
        for cmd in io.take("dock/start"):
            if cmd.command == "start" and cmd.request_id != self.request_id:
                self.request_id = int(cmd.request_id)
                self.planned_for_request = None
                # A new request plans from what is sensed from now on: the newest frame or pose
                # may still be from before it (in simulation: the previous episode's scene).
                self.request_t = io.now
                self.odom_history.clear()
                self.planner.reset()
            elif cmd.command == "cancel":
                self.request_id = None
        if self.request_id is None:
            return
        status = io.latest("dock/status")
        plan_request = int(status.plan_request) if status is not None else 1
        if status is not None and status.phase in ("docked", "failed", "idle", "undocking", "undocked"):
            return
        self.planner.step(io, status, (self.request_id, plan_request))
        self._heartbeat(io)  # after the work: a step that hangs in it sends none

    def publish_plan(self, io: NodeIO, stamp: float, xy: np.ndarray, yaw: np.ndarray) -> None:
        """Publish a plan (``base_link`` at ``stamp``) on ``dock/plan``."""
        self.plan_count += 1
        io.publish("dock/plan", msgs.path_from_arrays(stamp, xy, yaw, "base_link"))

    def camera_frames(self, io: NodeIO):
        """``(color, camera_info, depth | None)`` of the newest frames taken since the current
        docking request, or None before colour and info (an older frame may show another scene)."""
        color = io.latest(CAMERA_TOPICS["color"])
        info = io.latest(CAMERA_TOPICS["info"])
        depth = io.latest(CAMERA_TOPICS["depth"])
        if color is None or info is None or msgs.stamp_s(color.header) < self.request_t:
            return None
        if depth is not None and msgs.stamp_s(depth.header) < self.request_t:
            depth = None
        return color, info, depth


def replan_from(
    dock_rel: tuple[float, float, float],
    contact_offset_m: float,
    params,
    near_vdp_m: float = 0.3,
    corridor_m: float = 0.03,
    corridor_yaw: float = math.radians(10.0),
):
    """A corrective re-plan from the robot's current pose, or None where re-planning would hurt.

    Far from the virtual docking point: the full VPG plan again. In the docking corridor, facing
    the dock: straight in to the real docking point (a VPG re-plan there would turn the robot
    around to reach a virtual point behind it). Near the virtual point (turning onto the axis):
    none, the running plan finishes the rotation.
    """
    from policies.expert.vpg import plan_vpg

    robot_in_dock = se2_relative(dock_rel, (0.0, 0.0, 0.0))  # robot pose in the dock frame
    xd, yd, yawd = robot_in_dock
    vdp_x = contact_offset_m + params.standoff_m
    facing = abs(math.remainder(yawd - math.pi, 2 * math.pi)) < corridor_yaw
    if math.hypot(xd - vdp_x, yd) > near_vdp_m and xd > vdp_x:
        return plan_vpg((0.0, 0.0, 0.0), dock_rel, contact_offset_m, params)
    if facing and abs(yd) < corridor_m and contact_offset_m + 0.02 < xd <= vdp_x + 0.05:
        # Straight in: square up to the docking heading in place, then drive along it. The
        # charging plates need the heading (about 1 degree), a lateral offset of a centimetre
        # or two they tolerate; aiming at the real docking point instead would leave a heading
        # error of offset / distance.
        dx, dy, dth = dock_rel
        docked_yaw = math.remainder(dth + math.pi, 2 * math.pi)
        ax, ay = math.cos(dth), math.sin(dth)  # dock x axis in the robot frame
        along = xd - contact_offset_m  # distance still to go along the axis
        end = np.array([-along * ax, -along * ay])  # robot position moved along -axis by `along`
        n = max(2, int(math.ceil(along / params.step_m)) + 1)
        line = np.linspace([0.0, 0.0], end, n)
        xy = np.concatenate([[[0.0, 0.0]], line])
        yaw = np.concatenate([[0.0], np.full(n, docked_yaw)])
        return xy, yaw
    return None


class ControllerNode(Node):
    """EKF odometry + docking state machine + DWA; publishes ``cmd_vel`` and ``dock/status``."""

    name = "controller"
    period_s = 0.04
    inputs: ClassVar[list[Input]] = [
        Input("odom", msgs.ODOMETRY, staleness_s=0.3, queue_size=64),
        Input("livox/imu", msgs.IMU, staleness_s=0.3, queue_size=256),
        Input("livox/lidar", msgs.POINTCLOUD2, staleness_s=0.5, queue_size=1),
        Input("dock/plan", msgs.PATH, queue_size=4),
        Input("dock/start", msgs.DOCK_COMMAND, queue_size=4),
        Input("dock/policy_event", msgs.STRING, staleness_s=1.0, queue_size=4),
        Input("battery_state", msgs.BATTERY_STATE, staleness_s=0.5, queue_size=1),
    ]
    outputs: ClassVar[list[Output]] = [
        Output("cmd_vel", msgs.TWIST, qos="command"),
        Output("odometry/filtered", msgs.ODOMETRY),
        Output("dock/status", msgs.DOCK_STATUS),
    ]

    def __init__(
        self,
        contact_offset_m: float = DEFAULT_CONTACT_OFFSET_M,
        lidar_mount_xyz: list[float] | None = None,
        use_ekf: bool = True,
        docking: dict[str, Any] | None = None,
        policy_timeout_s: float | None = None,
        lidar_format: str = "pointcloud2",
    ):
        from policies.control.docking import DockingParams

        # pointcloud2: sensor_msgs/PointCloud2 (livox_ros_driver2 xfer_format 0, the simulated
        # MID-360); livox_custom: its CustomMsg (xfer_format 1), each point deskewed by its own time.
        if lidar_format not in LIDAR_FORMATS:
            raise ValueError(f"ControllerNode: lidar_format={lidar_format!r}, one of {LIDAR_FORMATS}")
        self.lidar_format = lidar_format
        if lidar_format == "livox_custom":
            custom = Input("livox/lidar", msgs.LIVOX_CUSTOM_MSG, staleness_s=0.5, queue_size=1)
            self.inputs = [custom if i.name == "livox/lidar" else i for i in type(self).inputs]  # type: ignore[misc]

        if policy_timeout_s is not None and not float(policy_timeout_s) > 0:
            raise ValueError(f"ControllerNode: policy_timeout_s={policy_timeout_s!r} must be positive")
        # None: the policy's liveness is not watched (simulation, where a killed policy is a fault
        # under test); on the robot the launch file sets it with the policy's heartbeat_period_s.
        self.policy_timeout_s = None if policy_timeout_s is None else float(policy_timeout_s)
        self._policy_heard_t = -math.inf
        self.contact_offset_m = float(contact_offset_m)
        self.lidar_mount = np.asarray(lidar_mount_xyz or _default_lidar_mount(), dtype=np.float64)
        self.use_ekf = use_ekf
        self.docking_params = DockingParams(contact_offset_m=self.contact_offset_m, **(docking or {}))
        self._docking_s = 0.0  # wall time in the docking state machine (profiling: timings())
        self._cloud_msg: Any = None  # the last decoded LiDAR message and its obstacle points
        self._cloud_obstacles: np.ndarray | None = None
        self._new_episode()

    def _new_episode(self) -> None:
        from policies.control.docking import DockingStateMachine
        from policies.control.ekf import PlanarEkf

        self.sm = DockingStateMachine(self.docking_params)
        self.ekf = PlanarEkf()
        self.ekf_initialised = False
        self.history: deque = deque(maxlen=400)
        self.request_id: int | None = None
        self.plan_id = 0
        self.last_wheel: tuple | None = None
        self._queue: list = []
        self._imu_t = -math.inf

    def _fuse(self, io: NodeIO) -> tuple[float, float, float] | None:
        """Feed odometry and gyro to the EKF in time order; return the newest fused pose.

        The IMU stream may lag the wheel odometry (another process, another path), so
        odometry newer than the newest gyro sample is held back until the gyro catches up:
        an EKF fed out of order would let the slipping wheels win every time.
        """
        odoms = io.take("odom")
        imus = io.take("livox/imu") if self.use_ekf else []
        self._queue += [(msgs.stamp_s(m.header), 0, m) for m in odoms]
        self._queue += [(msgs.stamp_s(m.header), 1, m) for m in imus]
        self._queue.sort(key=lambda e: (e[0], e[1]))
        if imus:
            self._imu_t = max(self._imu_t, msgs.stamp_s(imus[-1].header))
        newest = self._queue[-1][0] if self._queue else -math.inf
        # Without gyro for 0.1 s (IMU dead or disabled) odometry alone goes through.
        cutoff = self._imu_t if self.use_ekf and newest - self._imu_t < 0.1 else math.inf
        ready = [e for e in self._queue if e[0] <= cutoff + 1e-9]
        self._queue = [e for e in self._queue if e[0] > cutoff + 1e-9]
        for t, kind, m in ready:
            if not self.ekf_initialised:
                if kind != 0:
                    continue
                x, y, yaw, _, _ = msgs.odometry_to_tuple(m)
                self.ekf.reset((x, y, yaw), t)
                self.ekf_initialised = True
            self.ekf.advance_to(t)
            if kind == 0:
                _, _, _, v, w = msgs.odometry_to_tuple(m)
                self.last_wheel = msgs.odometry_to_tuple(m)
                self.ekf.update_odom(v, w)
            else:
                self.ekf.update_gyro(m.angular_velocity.z)
            self.history.append((t, self.pose()))
        return self.pose() if self.ekf_initialised else None

    def pose(self) -> tuple[float, float, float]:
        if self.use_ekf or self.last_wheel is None:
            return self.ekf.pose
        return tuple(self.last_wheel[:3])

    def step(self, io: NodeIO) -> None:
        from policies.control.docking import DockingInputs, Plan

        start = cancel = undock = False
        for cmd in io.take("dock/start"):
            if cmd.command == "start" and cmd.request_id != self.request_id:
                self._new_episode()
                self.request_id = int(cmd.request_id)
                start = True
                self._policy_heard_t = io.now  # the policy's clock starts with the request
            elif cmd.command == "undock" and cmd.request_id != self.request_id:
                self.request_id = int(cmd.request_id)  # its status carries the undock's id
                undock = True
            elif cmd.command == "cancel":
                cancel = True
        pose, velocity = self._estimate(io)
        if pose is not None:
            io.publish("odometry/filtered", msgs.odometry(io.now, *pose, *velocity))
        obstacles = self._obstacles(io)
        plan = None
        for p in io.take("dock/plan"):
            self._policy_heard_t = io.now
            xy, yaw = msgs.path_to_arrays(p)
            origin = _pose_at(self.history, msgs.stamp_s(p.header)) or pose
            if origin is not None:
                self.plan_id += 1
                plan = Plan(xy=xy, yaw=yaw, origin_odom=origin, plan_id=self.plan_id)
        visible = None
        for ev in io.take("dock/policy_event"):
            self._policy_heard_t = io.now
            with contextlib.suppress(ValueError, AttributeError):
                event = json.loads(ev.data)
                if "visible" in event:  # a heartbeat ({"alive": true}) says nothing about the dock
                    seen = event["visible"]
                    visible = None if seen is None else bool(seen)
        battery = io.latest("battery_state")
        contact = (
            None if battery is None else battery.power_supply_status == msgs.POWER_SUPPLY_STATUS_CHARGING
        )
        inputs = DockingInputs(
            pose=pose,
            velocity=velocity,
            obstacles_xy=obstacles,
            plan=plan,
            start=start,
            cancel=cancel,
            undock=undock,
            dock_visible=visible,
            contact=contact,
            policy_alive=None
            if self.policy_timeout_s is None
            else io.now - self._policy_heard_t <= self.policy_timeout_s + 1e-9,
        )
        t0 = time.perf_counter()
        (v, w), status = self.sm.update(io.now, inputs)
        self._docking_s += time.perf_counter() - t0
        io.publish("cmd_vel", msgs.twist(v, w))
        io.publish(
            "dock/status",
            msgs.make(
                msgs.DOCK_STATUS,
                header=io.now,
                request_id=self.request_id or 0,
                phase=status.phase,
                result_code="success" if status.phase == "docked" else (status.failure or ""),
                message=status.detail[:200],
                retries=status.retries,
                plan_request=status.plan_request,
            ),
        )

    def _estimate(self, io: NodeIO) -> tuple[tuple[float, float, float] | None, tuple[float, float] | None]:
        """(pose, velocity) in the odometry frame from wheel odometry + gyro, or (None, None) if stale."""
        self._fuse(io)
        if io.latest("odom") is None or not self.ekf_initialised:
            return None, None
        return self.pose(), self.ekf.velocity

    def _obstacles(self, io: NodeIO) -> np.ndarray | None:
        """Obstacle points (N, 2) in ``base_link`` from the newest LiDAR cloud, or None if stale."""
        cloud = io.latest("livox/lidar")
        if cloud is None:
            return None
        if cloud is self._cloud_msg:
            # A 10 Hz cloud serves 2-3 control cycles: decode and filter it once, and hand the
            # controller the same array (its per-frame cache then hits as well).
            return self._cloud_obstacles
        if self.lidar_format == "livox_custom":
            # Each point back to where it was at the scan's end, the base moving as the EKF says.
            from bridge.livox import deskew

            t = cloud.offset_ns.astype(np.float64) * 1e-9
            v, w = self.ekf.velocity if self.ekf_initialised else (0.0, 0.0)
            pts = deskew(cloud.xyz, t, float(t.max()) if len(t) else 0.0, v, w, tuple(self.lidar_mount))
        else:
            pts = msgs.pointcloud_to_array(cloud)
        # Points between 5 cm above the floor and the robot's height are obstacles.
        z = pts[:, 2] + self.lidar_mount[2]
        keep = (z > 0.05) & (z < 0.6)
        obstacles = pts[keep, :2].astype(np.float64) + self.lidar_mount[:2]
        obstacles.flags.writeable = False  # shared by the cycles of this frame
        self._cloud_msg, self._cloud_obstacles = cloud, obstacles
        return obstacles

    def timings(self) -> dict[str, float]:
        return {"docking": self._docking_s}

    def stop(self, io: NodeIO) -> None:
        # Zero velocity on every exit path; the base watchdog stops it anyway after 0.5 s.
        io.publish("cmd_vel", msgs.twist(0.0, 0.0))


LIDAR_FORMATS = ("pointcloud2", "livox_custom")


def _default_lidar_mount() -> list[float]:
    from robots.scout_mini import lidar_mount_xyz

    return lidar_mount_xyz()
