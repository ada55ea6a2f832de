"""ROS 2 messages on the wire: CDR via rosbags, numpy conversions, validation.

Everything that crosses a process boundary is a standard ROS 2 message (or one of the
``cosim_msgs`` types defined in ``bridge/msg``) serialized as little-endian CDR, exactly
what rmw implementations put on DDS and what zenoh-bridge-ros2dds forwards. Nothing is
ever pickled.

Receive-side validation (:func:`validate`) rejects messages that would poison a
consumer: image geometry that disagrees with the data, unknown encodings, non-finite
values where the consumer needs finite ones, and undecodable bytes. The transport counts
and logs rejections per key (see :mod:`bridge.transport`).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

MSG_DIR = Path(__file__).parent / "msg"

# Short names used throughout the code base.
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
PATH = "nav_msgs/msg/Path"
CLOCK = "rosgraph_msgs/msg/Clock"
STRING = "std_msgs/msg/String"
BATTERY_STATE = "sensor_msgs/msg/BatteryState"
TICK = "cosim_msgs/msg/Tick"
TICK_ACK = "cosim_msgs/msg/TickAck"
HEARTBEAT = "cosim_msgs/msg/Heartbeat"
DOCK_COMMAND = "cosim_msgs/msg/DockCommand"
DOCK_STATUS = "cosim_msgs/msg/DockStatus"
SIM_STATE = "cosim_msgs/msg/SimState"
GROUND_TRUTH = "cosim_msgs/msg/GroundTruth"
EPISODE_CONTROL = "cosim_msgs/msg/EpisodeControl"
EVENT = "cosim_msgs/msg/Event"
CAN_FRAME = "can_msgs/msg/Frame"
BOOL = "std_msgs/msg/Bool"
LIVOX_CUSTOM_MSG = "livox_ros_driver2/msg/CustomMsg"  # decoded as bridge.livox.LivoxScan
# Nav2's docking action (nav2_msgs/action/DockRobot) as its service and topic parts, and the
# action cancel service; rosbags names a service part "pkg/srv/msg/Name".
DOCK_ROBOT_SEND_GOAL_REQUEST = "nav2_msgs/action/DockRobot_SendGoal_Request"
DOCK_ROBOT_SEND_GOAL_RESPONSE = "nav2_msgs/action/DockRobot_SendGoal_Response"
DOCK_ROBOT_GET_RESULT_REQUEST = "nav2_msgs/action/DockRobot_GetResult_Request"
DOCK_ROBOT_GET_RESULT_RESPONSE = "nav2_msgs/action/DockRobot_GetResult_Response"
DOCK_ROBOT_FEEDBACK = "nav2_msgs/action/DockRobot_FeedbackMessage"
UNDOCK_ROBOT_SEND_GOAL_REQUEST = "nav2_msgs/action/UndockRobot_SendGoal_Request"
UNDOCK_ROBOT_SEND_GOAL_RESPONSE = "nav2_msgs/action/UndockRobot_SendGoal_Response"
UNDOCK_ROBOT_GET_RESULT_REQUEST = "nav2_msgs/action/UndockRobot_GetResult_Request"
UNDOCK_ROBOT_GET_RESULT_RESPONSE = "nav2_msgs/action/UndockRobot_GetResult_Response"
CANCEL_GOAL_REQUEST = "action_msgs/srv/msg/CancelGoal_Request"
CANCEL_GOAL_RESPONSE = "action_msgs/srv/msg/CancelGoal_Response"
GOAL_STATUS_ARRAY = "action_msgs/msg/GoalStatusArray"

# Image encodings we produce and accept: encoding -> (channels, numpy dtype).
IMAGE_ENCODINGS: dict[str, tuple[int, np.dtype]] = {
    "rgb8": (3, np.dtype(np.uint8)),
    "bgr8": (3, np.dtype(np.uint8)),
    "mono8": (1, np.dtype(np.uint8)),
    "16UC1": (1, np.dtype(np.uint16)),
    "mono16": (1, np.dtype(np.uint16)),
    "32FC1": (1, np.dtype(np.float32)),
}

POINTFIELD_FLOAT32 = 7
XYZI_FIELDS = ("x", "y", "z", "intensity")

# Receive-side bounds. A message's own fields size what a consumer allocates (a CameraInfo of
# 4G x 4G pixels passes every other check), so the sizes real sensors have are the limit.
MAX_IMAGE_SIDE = 16384
"""Largest width or height of an Image or CameraInfo (the D455 streams at most 1280 x 800)."""
MAX_POINT_STEP = 1024
"""Largest PointCloud2 point_step in bytes (Livox points are 26 bytes, Ouster's 48)."""
NANOSEC_PER_SEC = 1_000_000_000


class MessageError(ValueError):
    """A message that must not be passed on; ``reason`` is short and stable for counting."""

    def __init__(self, msgtype: str, reason: str):
        super().__init__(f"{msgtype}: {reason}")
        self.msgtype = msgtype
        self.reason = reason


@cache
def typestore():
    """The process-wide typestore: ROS 2 Humble types plus ``bridge/msg/*/msg/*.msg``."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    add: dict[str, Any] = {}
    for kind in ("msg", "srv", "action"):  # actions and services as their message parts
        for path in sorted(MSG_DIR.glob(f"*/{kind}/*.msg")):
            name = f"{path.parent.parent.name}/{kind}/{path.stem}"
            add.update(get_types_from_msg(path.read_text(), name))
    store.register(add)
    return store


def msg_class(msgtype: str):
    try:
        return typestore().types[msgtype]
    except KeyError:
        raise KeyError(f"unknown message type {msgtype!r}") from None


def serialize(msg: Any, msgtype: str | None = None) -> bytes:
    msgtype = msgtype or msg.__msgtype__
    if msgtype == IMAGE:
        return _serialize_image(msg)
    return bytes(typestore().serialize_cdr(msg, msgtype))


_CDR_LE = b"\x00\x01\x00\x00"  # CDR encapsulation header: little-endian plain CDR


def _cdr_string(buf: bytearray, text: str) -> None:
    raw = text.encode()
    buf += (-len(buf) % 4) * b"\x00"
    buf += struct.pack("<I", len(raw) + 1) + raw + b"\x00"


def _serialize_image(msg: Any) -> bytes:
    """sensor_msgs/Image to CDR with one copy of the pixels (rosbags zero-fills, then copies twice).

    Byte-identical to rosbags' ``serialize_cdr`` (tests check it); images are the largest and
    most frequent payloads, so this is the transport's hot path.
    """
    body = bytearray()
    body += struct.pack("<iI", msg.header.stamp.sec, msg.header.stamp.nanosec)
    _cdr_string(body, msg.header.frame_id)
    body += (-len(body) % 4) * b"\x00"
    body += struct.pack("<II", msg.height, msg.width)
    _cdr_string(body, msg.encoding)
    body += struct.pack("<B", msg.is_bigendian)
    body += (-len(body) % 4) * b"\x00"
    data = memoryview(np.ascontiguousarray(msg.data, dtype=np.uint8)).cast("B")
    body += struct.pack("<II", msg.step, data.nbytes)
    return b"".join((_CDR_LE, body, data))


# --- lockstep control fast path ----------------------------------------------------------
# Tick and TickAck go out once per tick per participant. A process that slept through the
# previous tick runs with cold caches, and rosbags' generic (de)serializers then cost 15-35 us
# each (vs 2-5 us hot); these struct codecs touch far less code. Byte-identical to rosbags
# in both directions (tests check it on random inputs); garbage raises MessageError.

_U32 = struct.Struct("<I")


@dataclass(frozen=True)
class TickData:
    tick: int
    stamp_s: float
    dt: float
    expected: dict[str, int]  # key -> messages tagged with this tick


@dataclass(frozen=True)
class TickAckData:
    node: str
    tick: int
    counts: dict[str, int]  # key -> messages published (tagged tick + 1)
    step_wall_s: float


def _align(body: bytearray, n: int) -> None:
    body += (-len(body) % n) * b"\x00"


def _put_counts(body: bytearray, counts: dict[str, int]) -> None:
    _align(body, 4)
    body += _U32.pack(len(counts))
    for key in counts:
        _cdr_string(body, key)
    _align(body, 4)
    body += _U32.pack(len(counts))
    body += struct.pack(f"<{len(counts)}I", *counts.values())


# Bodies are built without the 4-byte encapsulation header (CDR aligns relative to the body),
# as _serialize_image does.
def encode_tick(tick: int, stamp_s: float, dt: float, expected: dict[str, int]) -> bytes:
    ns = int(round(stamp_s * 1e9))
    body = bytearray(struct.pack("<QiId", tick, ns // 1_000_000_000, ns % 1_000_000_000, dt))
    _put_counts(body, expected)
    return _CDR_LE + bytes(body)


def encode_tick_ack(node: str, tick: int, counts: dict[str, int], step_wall_s: float) -> bytes:
    body = bytearray()
    _cdr_string(body, node)
    _align(body, 8)
    body += struct.pack("<Q", tick)
    _put_counts(body, counts)
    _align(body, 8)
    body += struct.pack("<d", step_wall_s)
    return _CDR_LE + bytes(body)


class _Reader:
    def __init__(self, data: bytes, msgtype: str):
        if len(data) < 4 or data[:4] != _CDR_LE:
            raise MessageError(msgtype, "not little-endian plain CDR")
        self.data, self.pos, self.msgtype = data, 4, msgtype

    def take(self, fmt: struct.Struct, align: int) -> tuple:
        self.pos += -(self.pos - 4) % align
        end = self.pos + fmt.size
        if end > len(self.data):
            raise MessageError(self.msgtype, "truncated CDR")
        out = fmt.unpack_from(self.data, self.pos)
        self.pos = end
        return out

    def string(self) -> str:
        (n,) = self.take(_U32, 4)
        end = self.pos + n
        if n == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise MessageError(self.msgtype, "bad CDR string")
        try:
            text = self.data[self.pos : end - 1].decode()
        except UnicodeDecodeError:
            raise MessageError(self.msgtype, "bad CDR string") from None
        self.pos = end
        return text

    def counts(self) -> dict[str, int]:
        (n,) = self.take(_U32, 4)
        if n > len(self.data):
            raise MessageError(self.msgtype, "bad sequence length")
        keys = [self.string() for _ in range(n)]
        (m,) = self.take(_U32, 4)
        if m != n:
            raise MessageError(self.msgtype, f"{n} keys but {m} counts")
        values = self.take(struct.Struct(f"<{m}I"), 4)
        return dict(zip(keys, values, strict=True))


def decode_tick(data: bytes) -> TickData:
    r = _Reader(data, TICK)
    tick, sec, nanosec, dt = r.take(_TICK_HEAD, 8)
    if nanosec >= NANOSEC_PER_SEC:
        raise MessageError(TICK, f"stamp nanosec {nanosec} >= 10**9")
    expected = r.counts()
    stamp = sec + nanosec * 1e-9
    if not (math.isfinite(dt) and dt >= 0):
        raise MessageError(TICK, "non-finite or negative dt")
    return TickData(tick, stamp, dt, expected)


def decode_tick_ack(data: bytes) -> TickAckData:
    r = _Reader(data, TICK_ACK)
    node = r.string()
    (tick,) = r.take(_U64, 8)
    counts = r.counts()
    (step_wall_s,) = r.take(_F64, 8)
    return TickAckData(node, tick, counts, step_wall_s)


_TICK_HEAD = struct.Struct("<QiId")
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """Decode CDR bytes; any decoding failure becomes a :class:`MessageError`.

    The payload goes in as a memoryview: rosbags slices off the 4-byte encapsulation header,
    which copies a ``bytes`` object but not a view, so array fields (Image/PointCloud2 data)
    come out as read-only numpy views onto the received payload instead of copies.
    """
    if msgtype == LIVOX_CUSTOM_MSG:
        # 20,000 points a scan as Python objects would cost tens of ms: read into arrays instead.
        from bridge.livox import custom_msg_arrays

        try:
            return custom_msg_arrays(data)
        except MessageError:
            raise
        except Exception as exc:  # anything else on garbage is a rejection too
            raise MessageError(msgtype, f"undecodable CDR ({type(exc).__name__})") from None
    try:
        return typestore().deserialize_cdr(memoryview(data), msgtype)
    except Exception as exc:  # rosbags raises assorted errors on garbage
        raise MessageError(msgtype, f"undecodable CDR ({type(exc).__name__})") from None


def msg_definition(msgtype: str) -> str:
    """Concatenated .msg text with dependencies, as rosbag2 stores it in MCAP ``ros2msg`` schemas."""
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return text


# --- time and geometry helpers -------------------------------------------------------------


def time_msg(t_s: float):
    Time = msg_class("builtin_interfaces/msg/Time")
    ns = int(round(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(t_s: float, frame_id: str = ""):
    return msg_class("std_msgs/msg/Header")(stamp=time_msg(t_s), frame_id=frame_id)


def stamp_s(hdr_or_time: Any) -> float:
    t = getattr(hdr_or_time, "stamp", hdr_or_time)
    return t.sec + t.nanosec * 1e-9


def quat_from_yaw(yaw: float):
    Q = msg_class("geometry_msgs/msg/Quaternion")
    return Q(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def yaw_from_quat(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0):
    return msg_class("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def pose(x: float, y: float, yaw: float, z: float = 0.0):
    P = msg_class("geometry_msgs/msg/Pose")
    Pt = msg_class("geometry_msgs/msg/Point")
    return P(position=Pt(x=float(x), y=float(y), z=float(z)), orientation=quat_from_yaw(yaw))


# --- constructors -----------------------------------------------------------------------


def twist(v: float, w: float):
    return msg_class(TWIST)(linear=vector3(v), angular=vector3(0.0, 0.0, w))


def clock(t_s: float):
    return msg_class(CLOCK)(clock=time_msg(t_s))


def string(text: str):
    return msg_class(STRING)(data=text)


def _cov36(diag: tuple[float, ...] | None) -> np.ndarray:
    cov = np.zeros(36, dtype=np.float64)
    if diag is not None:
        cov[::7] = diag
    return cov


def odometry(
    t_s: float,
    x: float,
    y: float,
    yaw: float,
    v: float,
    w: float,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    pose_cov_diag: tuple[float, ...] | None = None,
    twist_cov_diag: tuple[float, ...] | None = None,
):
    Odom = msg_class(ODOMETRY)
    PWC = msg_class("geometry_msgs/msg/PoseWithCovariance")
    TWC = msg_class("geometry_msgs/msg/TwistWithCovariance")
    return Odom(
        header=header(t_s, frame_id),
        child_frame_id=child_frame_id,
        pose=PWC(pose=pose(x, y, yaw), covariance=_cov36(pose_cov_diag)),
        twist=TWC(twist=twist(v, w), covariance=_cov36(twist_cov_diag)),
    )


def odometry_to_tuple(msg: Any) -> tuple[float, float, float, float, float]:
    """(x, y, yaw, v, w) of a nav_msgs/Odometry."""
    p = msg.pose.pose
    return (
        p.position.x,
        p.position.y,
        yaw_from_quat(p.orientation),
        msg.twist.twist.linear.x,
        msg.twist.twist.angular.z,
    )


def pose_stamped(t_s: float, x: float, y: float, yaw: float, frame_id: str, z: float = 0.0):
    return msg_class(POSE_STAMPED)(header=header(t_s, frame_id), pose=pose(x, y, yaw, z))


def path_from_arrays(t_s: float, xy: np.ndarray, yaw: np.ndarray, frame_id: str = "base_link"):
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or yaw.shape != (xy.shape[0],):
        raise ValueError(f"path needs xy (L,2) and yaw (L,), got {xy.shape} and {yaw.shape}")
    hdr = header(t_s, frame_id)
    poses = [
        msg_class(POSE_STAMPED)(header=hdr, pose=pose(float(px), float(py), float(pyaw)))
        for (px, py), pyaw in zip(xy, yaw, strict=True)
    ]
    return msg_class(PATH)(header=hdr, poses=poses)


def path_to_arrays(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    n = len(msg.poses)
    xy = np.empty((n, 2))
    yaw = np.empty(n)
    for i, ps in enumerate(msg.poses):
        xy[i] = ps.pose.position.x, ps.pose.position.y
        yaw[i] = yaw_from_quat(ps.pose.orientation)
    return xy, yaw


def image_from_array(array: np.ndarray, t_s: float, frame_id: str, encoding: str | None = None):
    """H x W x 3 uint8 -> rgb8, H x W uint16 -> 16UC1; the data field shares the array's memory."""
    array = np.ascontiguousarray(array)
    if encoding is None:
        if array.ndim == 3 and array.shape[2] == 3 and array.dtype == np.uint8:
            encoding = "rgb8"
        elif array.ndim == 2 and array.dtype == np.uint16:
            encoding = "16UC1"
        elif array.ndim == 2 and array.dtype == np.uint8:
            encoding = "mono8"
        elif array.ndim == 2 and array.dtype == np.float32:
            encoding = "32FC1"
        else:
            raise ValueError(f"no image encoding for array {array.shape} {array.dtype}")
    channels, dtype = IMAGE_ENCODINGS[encoding]
    if array.dtype != dtype:
        raise ValueError(f"encoding {encoding} needs dtype {dtype}, got {array.dtype}")
    h, w = array.shape[:2]
    return msg_class(IMAGE)(
        header=header(t_s, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * channels * dtype.itemsize,
        data=array.reshape(-1).view(np.uint8),
    )


def image_to_array(msg: Any) -> np.ndarray:
    """A validated Image -> H x W x C (or H x W) view onto the message's bytes (no copy)."""
    validate(msg, IMAGE)
    channels, dtype = IMAGE_ENCODINGS[msg.encoding]
    data = np.asarray(msg.data, dtype=np.uint8)
    rows = data.reshape(msg.height, msg.step)[:, : msg.width * channels * dtype.itemsize]
    arr = rows.view(dtype if not msg.is_bigendian else dtype.newbyteorder(">"))
    return (
        arr.reshape(msg.height, msg.width, channels) if channels > 1 else arr.reshape(msg.height, msg.width)
    )


def camera_info(
    t_s: float,
    frame_id: str,
    width: int,
    height: int,
    K: np.ndarray,
    D: np.ndarray | None = None,
    distortion_model: str = "plumb_bob",
):
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    D = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64).reshape(-1)
    P = np.zeros((3, 4))
    P[:, :3] = K
    CI = msg_class(CAMERA_INFO)
    ROI = msg_class("sensor_msgs/msg/RegionOfInterest")
    return CI(
        header=header(t_s, frame_id),
        height=int(height),
        width=int(width),
        distortion_model=distortion_model,
        d=D,
        k=K.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=P.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=ROI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def pointcloud_from_array(points: np.ndarray, t_s: float, frame_id: str = "livox_frame"):
    """N x 4 float32 (x, y, z, intensity) -> PointCloud2 sharing the array's memory."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"point cloud needs N x 4 float32, got {points.shape}")
    PF = msg_class("sensor_msgs/msg/PointField")
    fields = [
        PF(name=n, offset=4 * i, datatype=POINTFIELD_FLOAT32, count=1) for i, n in enumerate(XYZI_FIELDS)
    ]
    n = points.shape[0]
    return msg_class(POINTCLOUD2)(
        header=header(t_s, frame_id),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * n,
        data=points.reshape(-1).view(np.uint8),
        is_dense=True,
    )


def pointcloud_to_array(msg: Any) -> np.ndarray:
    """A validated PointCloud2 -> N x 4 float32 (x, y, z, intensity).

    Our own 16-byte layout gives a view (no copy); other layouts (livox_ros_driver2's
    26-byte points with tag, line and timestamp) are gathered into a new array.
    """
    validate(msg, POINTCLOUD2)
    return _xyzi_view(msg, _xyzi_offsets(msg))


def imu(
    t_s: float,
    gyro: np.ndarray,
    accel: np.ndarray,
    frame_id: str = "livox_frame",
    gyro_var: float = 0.0,
    accel_var: float = 0.0,
):
    Imu = msg_class(IMU)
    Q = msg_class("geometry_msgs/msg/Quaternion")
    ocov = np.zeros(9)
    ocov[0] = -1.0  # orientation not provided (REP-145)
    return Imu(
        header=header(t_s, frame_id),
        orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=ocov,
        angular_velocity=vector3(*gyro),
        angular_velocity_covariance=np.eye(3).reshape(-1) * gyro_var,
        linear_acceleration=vector3(*accel),
        linear_acceleration_covariance=np.eye(3).reshape(-1) * accel_var,
    )


POWER_SUPPLY_STATUS_CHARGING = 1
POWER_SUPPLY_STATUS_DISCHARGING = 2


def battery_state(
    t_s: float,
    charging: bool,
    voltage: float = 25.2,
    percentage: float = 0.8,
    frame_id: str = "base_link",
    current: float = float("nan"),
):
    """sensor_msgs/BatteryState; ``power_supply_status`` CHARGING while the dock's contacts conduct.
    Unknown quantities are NaN, as the message definition says."""
    return msg_class(BATTERY_STATE)(
        header=header(t_s, frame_id),
        voltage=float(voltage),
        temperature=float("nan"),
        current=float(current),
        charge=float("nan"),
        capacity=float("nan"),
        design_capacity=float("nan"),
        percentage=float(percentage),
        power_supply_status=POWER_SUPPLY_STATUS_CHARGING if charging else POWER_SUPPLY_STATUS_DISCHARGING,
        power_supply_health=1,
        power_supply_technology=3,
        present=True,
        cell_voltage=np.zeros(0, np.float32),
        cell_temperature=np.zeros(0, np.float32),
        location="base",
        serial_number="",
    )


CAN_MAX_DLC = 8
CAN_STD_ID_MAX = 0x7FF
CAN_EXT_ID_MAX = 0x1FFFFFFF


def can_frame(
    t_s: float,
    arbitration_id: int,
    data: bytes,
    *,
    is_extended: bool = False,
    is_rtr: bool = False,
    is_error: bool = False,
    frame_id: str = "",
):
    """can_msgs/Frame of one CAN frame; ``data`` (at most 8 bytes) is zero-padded to the fixed array."""
    if len(data) > CAN_MAX_DLC:
        raise ValueError(f"can_frame: {len(data)} data bytes, a classic CAN frame holds at most 8")
    padded = np.zeros(CAN_MAX_DLC, dtype=np.uint8)
    padded[: len(data)] = np.frombuffer(bytes(data), dtype=np.uint8)
    return make(
        CAN_FRAME,
        header=header(t_s, frame_id),
        id=int(arbitration_id),
        is_rtr=bool(is_rtr),
        is_extended=bool(is_extended),
        is_error=bool(is_error),
        dlc=len(data),
        data=padded,
    )


def boolean(value: bool):
    return make(BOOL, data=bool(value))


def make(msgtype: str, **fields: Any):
    """Build any registered message; ``header`` may be given as a float stamp."""
    cls = msg_class(msgtype)
    if "header" in fields and isinstance(fields["header"], (int, float)):
        fields["header"] = header(float(fields["header"]), fields.pop("frame_id", ""))
    return cls(**fields)


# --- validation ---------------------------------------------------------------------------


def _finite(msgtype: str, what: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise MessageError(msgtype, f"non-finite {what}")


def _check_stamp(msgtype: str, stamp: Any) -> None:
    # nanosec >= 10**9 is not a time: stamp_s() would put it up to 4 s in the future.
    if stamp.nanosec >= NANOSEC_PER_SEC:
        raise MessageError(msgtype, f"stamp nanosec {stamp.nanosec} >= 10**9")


def _check_image_size(msgtype: str, width: int, height: int) -> None:
    if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE:
        raise MessageError(msgtype, f"image size {width}x{height} beyond {MAX_IMAGE_SIDE} px a side")


def _validate_image(msg: Any) -> None:
    if msg.encoding not in IMAGE_ENCODINGS:
        raise MessageError(IMAGE, f"unsupported encoding {msg.encoding!r}")
    channels, dtype = IMAGE_ENCODINGS[msg.encoding]
    if msg.height <= 0 or msg.width <= 0:
        raise MessageError(IMAGE, f"empty image {msg.width}x{msg.height}")
    _check_image_size(IMAGE, msg.width, msg.height)
    row = msg.width * channels * dtype.itemsize
    if msg.step < row:
        raise MessageError(IMAGE, f"step {msg.step} < width*bytes_per_pixel {row}")
    if len(msg.data) != msg.step * msg.height:
        raise MessageError(IMAGE, f"data has {len(msg.data)} bytes, step*height is {msg.step * msg.height}")
    if dtype == np.float32:
        # Only the pixels of each row: padding bytes after them may hold anything.
        rows = np.asarray(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :row]
        pixels = rows.view(dtype.newbyteorder(">") if msg.is_bigendian else dtype)
        if not np.isfinite(pixels).all():
            raise MessageError(IMAGE, "non-finite pixels")


def _xyzi_offsets(msg: Any) -> tuple[int, int, int, int]:
    """Byte offsets of float32 x, y, z, intensity; other fields (Livox tag, line, timestamp) may follow."""
    by_name = {f.name: f for f in msg.fields}
    offsets = []
    for name in XYZI_FIELDS:
        f = by_name.get(name)
        if f is None or f.datatype != POINTFIELD_FLOAT32 or f.count not in (0, 1):
            raise MessageError(
                POINTCLOUD2, f"no float32 field {name!r} (fields: {[g.name for g in msg.fields]})"
            )
        if f.offset + 4 > msg.point_step:
            raise MessageError(
                POINTCLOUD2, f"field {name!r} at offset {f.offset} beyond point_step {msg.point_step}"
            )
        offsets.append(int(f.offset))
    return tuple(offsets)  # type: ignore[return-value]


def _validate_pointcloud(msg: Any) -> None:
    if msg.point_step > MAX_POINT_STEP:
        raise MessageError(POINTCLOUD2, f"point_step {msg.point_step} beyond {MAX_POINT_STEP} bytes")
    offsets = _xyzi_offsets(msg)
    if msg.is_bigendian:
        raise MessageError(POINTCLOUD2, "big-endian point clouds are not supported")
    n = msg.height * msg.width
    if msg.row_step != msg.width * msg.point_step or len(msg.data) != n * msg.point_step:
        raise MessageError(
            POINTCLOUD2, f"data has {len(msg.data)} bytes for {n} points of point_step {msg.point_step} bytes"
        )
    if not np.isfinite(_xyzi_view(msg, offsets)[:, :3]).all():
        raise MessageError(POINTCLOUD2, "non-finite point coordinates")


def _xyzi_view(msg: Any, offsets: tuple[int, int, int, int]) -> np.ndarray:
    data = np.asarray(msg.data, dtype=np.uint8)
    n = msg.height * msg.width
    if n == 0:
        return np.zeros((0, 4), np.float32)  # no record dtype needed (or possible) for no points
    if msg.point_step == 16 and offsets == (0, 4, 8, 12):
        return data.view(np.float32).reshape(n, 4)  # our own layout: a plain view
    dt = np.dtype(
        {
            "names": list(XYZI_FIELDS),
            "formats": ["<f4"] * 4,
            "offsets": list(offsets),
            "itemsize": msg.point_step,
        }
    )
    rec = data.view(dt)
    return np.stack([rec[name] for name in XYZI_FIELDS], axis=1)


def _validate_camera_info(msg: Any) -> None:
    if len(msg.k) != 9 or len(msg.p) != 12 or len(msg.r) != 9:
        raise MessageError(CAMERA_INFO, "K/R/P have the wrong length")
    _finite(CAMERA_INFO, "K/D/R/P", *msg.k, *msg.d, *msg.r, *msg.p)
    if msg.k[0] <= 0 or msg.k[4] <= 0 or msg.width <= 0 or msg.height <= 0:
        raise MessageError(CAMERA_INFO, "non-positive focal length or size")
    _check_image_size(CAMERA_INFO, msg.width, msg.height)


def _pose_values(p: Any) -> tuple[float, ...]:
    """The seven numbers of a geometry_msgs/Pose (position, orientation quaternion)."""
    o = p.orientation
    return (p.position.x, p.position.y, p.position.z, o.x, o.y, o.z, o.w)


def _validate_odometry(msg: Any) -> None:
    p, t = msg.pose.pose, msg.twist.twist
    _finite(ODOMETRY, "pose", *_pose_values(p))
    _finite(ODOMETRY, "twist", t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z)


def _validate_twist(msg: Any) -> None:
    _finite(
        TWIST,
        "velocity",
        msg.linear.x,
        msg.linear.y,
        msg.linear.z,
        msg.angular.x,
        msg.angular.y,
        msg.angular.z,
    )


def _validate_imu(msg: Any) -> None:
    a, g = msg.linear_acceleration, msg.angular_velocity
    _finite(IMU, "acceleration/angular velocity", a.x, a.y, a.z, g.x, g.y, g.z)
    if msg.orientation_covariance[0] != -1.0:  # REP-145: -1 means "no orientation estimate"
        q = msg.orientation
        _finite(IMU, "orientation", q.x, q.y, q.z, q.w)


def _validate_path(msg: Any) -> None:
    for i, ps in enumerate(msg.poses):
        if not all(math.isfinite(v) for v in _pose_values(ps.pose)):
            raise MessageError(PATH, f"non-finite pose {i}")


def _validate_pose_stamped(msg: Any) -> None:
    p = msg.pose
    _finite(POSE_STAMPED, "pose", *_pose_values(p))


def _validate_sim_state(msg: Any) -> None:
    for name in ("qpos", "mocap_pos", "mocap_quat", "look_values", "imu_samples"):
        if not np.isfinite(np.asarray(getattr(msg, name))).all():
            raise MessageError(SIM_STATE, f"non-finite {name}")
    if len(msg.imu_samples) % 7:
        raise MessageError(SIM_STATE, "imu_samples length not a multiple of 7")
    if len(msg.look_keys) != len(msg.look_sizes) or int(np.sum(msg.look_sizes)) != len(msg.look_values):
        raise MessageError(SIM_STATE, "look_keys/look_sizes/look_values disagree")


def _validate_can_frame(msg: Any) -> None:
    if msg.dlc > CAN_MAX_DLC:
        raise MessageError(CAN_FRAME, f"dlc {msg.dlc} > {CAN_MAX_DLC}")
    if len(msg.data) != CAN_MAX_DLC:
        raise MessageError(CAN_FRAME, f"data has {len(msg.data)} bytes, the array holds {CAN_MAX_DLC}")
    limit = CAN_EXT_ID_MAX if msg.is_extended else CAN_STD_ID_MAX
    if msg.id > limit:
        kind = "29-bit" if msg.is_extended else "11-bit"
        raise MessageError(CAN_FRAME, f"id 0x{msg.id:X} is not a {kind} CAN id")


_VALIDATORS = {
    CAN_FRAME: _validate_can_frame,
    IMAGE: _validate_image,
    POINTCLOUD2: _validate_pointcloud,
    CAMERA_INFO: _validate_camera_info,
    ODOMETRY: _validate_odometry,
    TWIST: _validate_twist,
    IMU: _validate_imu,
    PATH: _validate_path,
    POSE_STAMPED: _validate_pose_stamped,
    SIM_STATE: _validate_sim_state,
}


def stamps_of(msg: Any) -> Iterator[Any]:
    """The builtin_interfaces/Time fields a consumer reads as time: Header.stamp, Clock.clock, Tick.stamp."""
    hdr = getattr(msg, "header", None)
    if hdr is not None:
        yield hdr.stamp
    for name in ("clock", "stamp"):
        t = getattr(msg, name, None)
        if t is not None and hasattr(t, "nanosec"):
            yield t


def validate(msg: Any, msgtype: str) -> None:
    """Raise :class:`MessageError` if ``msg`` must not be passed on to a consumer."""
    if getattr(msg, "__msgtype__", msgtype) != msgtype:
        raise MessageError(msgtype, f"got a {msg.__msgtype__}")
    for stamp in stamps_of(msg):
        _check_stamp(msgtype, stamp)
    check = _VALIDATORS.get(msgtype)
    if check is not None:
        check(msg)


def decode(data: bytes | memoryview, msgtype: str) -> Any:
    """Deserialize and validate in one go (what every subscriber does).

    Raises only :class:`MessageError`: a validator tripping over a value nobody thought of
    (numpy refusing a layout, an overflow) is a rejection of that message too, never an
    exception that escapes into the transport's callback.
    """
    msg = deserialize(data, msgtype)
    try:
        validate(msg, msgtype)
    except MessageError:
        raise
    except Exception as exc:
        raise MessageError(msgtype, f"invalid message ({type(exc).__name__})") from exc
    return msg
