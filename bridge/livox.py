"""The MID-360's own scan message (livox_ros_driver2 ``xfer_format 1``) and deskewing it.

``livox_ros_driver2/msg/CustomMsg`` carries every point with its time (``offset_time``, ns after
``timebase``, the scan's first point). While the robot turns, a 100 ms scan is smeared: a wall
straight ahead bends by the angle turned during the scan. :func:`deskew` moves each point into
the sensor frame at one reference time (the scan's end), given the base's twist (constant over
the scan, as a 10 Hz scan at the stack's speeds allows) and the sensor's mount on ``base_link``.

:func:`custom_msg_arrays` reads the message straight from its CDR bytes into numpy (20-byte
points), checked against the generic deserializer (rosbags) in the tests: per-point Python
objects would cost tens of milliseconds a scan.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from bridge import messages as msgs

CUSTOM_MSG = msgs.LIVOX_CUSTOM_MSG
_STRIDE = 20  # 19 bytes of fields, the next point aligned to 4
_POINT = np.dtype(
    {
        "names": ["t", "x", "y", "z", "reflectivity", "tag", "line"],
        "formats": ["<u4", "<f4", "<f4", "<f4", "u1", "u1", "u1"],
        "offsets": [0, 4, 8, 12, 16, 17, 18],
        "itemsize": _STRIDE,
    }
)


@dataclass(frozen=True)
class LivoxScan:
    header: object  # std_msgs/Header (stamp, frame_id), as the message's
    stamp_s: float
    frame_id: str
    timebase_ns: int
    xyz: np.ndarray  # (N, 3) float32, sensor frame
    offset_ns: np.ndarray  # (N,) uint32, after timebase
    reflectivity: np.ndarray  # (N,) uint8


def custom_msg_arrays(data: bytes | memoryview) -> LivoxScan:
    """A CustomMsg's CDR bytes as arrays; :class:`bridge.messages.MessageError` when malformed."""
    buf = memoryview(data).cast("B")
    try:
        if bytes(buf[:2]) != b"\x00\x01":
            raise ValueError("not little-endian CDR")
        body = buf[4:]
        sec, nsec, n = struct.unpack_from("<iII", body, 0)
        frame = bytes(body[12 : 12 + n - 1]).decode()
        at = 12 + n
        at += -at % 8
        timebase, point_num = struct.unpack_from("<QI", body, at)
        at += 12 + 1 + 3  # point_num, lidar_id, rsvd[3]
        at += -at % 4
        (count,) = struct.unpack_from("<I", body, at)
        at += 4
        need = count * _STRIDE - (1 if count else 0)
        if count != point_num or len(body) - at < need:
            raise ValueError(f"{count} points listed, {point_num} announced, {len(body) - at} bytes left")
        raw = np.zeros(count * _STRIDE, np.uint8)
        raw[:need] = np.frombuffer(body, np.uint8, need, at)
        pts = np.frombuffer(raw, _POINT)
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        raise msgs.MessageError(CUSTOM_MSG, f"undecodable ({exc})") from None
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    stamp = sec + nsec * 1e-9
    header = msgs.header(stamp, frame)
    return LivoxScan(header, stamp, frame, int(timebase), xyz, pts["t"].copy(), pts["reflectivity"].copy())


def deskew(
    xyz: np.ndarray,
    t_s: np.ndarray,
    t_ref_s: float,
    v: float,
    w: float,
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Points taken at times ``t_s`` (sensor frame, mounted at ``mount_xyz`` on ``base_link``,
    axes aligned) moved into the sensor frame at ``t_ref_s``, the base moving at ``v``, ``w``."""
    dt = np.asarray(t_s, np.float64) - t_ref_s  # < 0: taken before the reference
    th = w * dt
    small = np.abs(th) < 1e-9
    safe_w = np.where(small, 1.0, w)
    dx = np.where(small, v * dt, v * np.sin(th) / safe_w)
    dy = np.where(small, 0.0, v * (1.0 - np.cos(th)) / safe_w)
    m = np.asarray(mount_xyz, np.float64)
    p = np.asarray(xyz, np.float64) + m  # base frame at the point's time
    c, s = np.cos(th), np.sin(th)
    x = c * p[:, 0] - s * p[:, 1] + dx  # the base's pose at the point's time, seen from t_ref
    y = s * p[:, 0] + c * p[:, 1] + dy
    return np.stack([x, y, p[:, 2]], axis=1) - m
