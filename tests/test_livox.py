"""MID-360 CustomMsg (xfer_format 1): the fast reader against rosbags, and deskew with a known answer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge import messages as msgs
from bridge.livox import CUSTOM_MSG, custom_msg_arrays, deskew


def _custom_msg(xyz, offsets_ns, timebase=1_700_000_000_000_000_000, stamp=12.5):
    ts = msgs.typestore()
    P = ts.types["livox_ros_driver2/msg/CustomPoint"]
    pts = [
        P(
            offset_time=int(t),
            x=float(p[0]),
            y=float(p[1]),
            z=float(p[2]),
            reflectivity=k % 256,
            tag=0,
            line=k % 4,
        )
        for k, (p, t) in enumerate(zip(xyz, offsets_ns, strict=True))
    ]
    msg = msgs.make(CUSTOM_MSG, header=stamp, frame_id="livox_frame", timebase=timebase, point_num=len(pts),
                    lidar_id=0, rsvd=np.zeros(3, np.uint8), points=pts)  # fmt: skip
    return msg, msgs.serialize(msg, CUSTOM_MSG)


@pytest.mark.parametrize("n", [0, 1, 7, 500])
def test_the_fast_reader_equals_the_generic_deserializer(n):
    rng = np.random.default_rng(n)
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    offsets = np.sort(rng.integers(0, 100_000_000, n))
    msg, data = _custom_msg(xyz, offsets)
    scan = custom_msg_arrays(data)
    ref = msgs.typestore().deserialize_cdr(data, CUSTOM_MSG)  # the generic reference, not the fast path
    assert scan.timebase_ns == ref.timebase and scan.frame_id == "livox_frame" and scan.stamp_s == 12.5
    assert np.array_equal(
        scan.xyz, np.array([[p.x, p.y, p.z] for p in ref.points], np.float32).reshape(-1, 3)
    )
    assert np.array_equal(scan.offset_ns, np.array([p.offset_time for p in ref.points], np.uint32))
    assert np.array_equal(scan.reflectivity, np.array([p.reflectivity for p in ref.points], np.uint8))
    if n:
        with pytest.raises(msgs.MessageError, match="CustomMsg"):
            custom_msg_arrays(data[:-5])  # cut inside the last point
    for junk in (b"", b"\x00\x01\x00\x00", rng.integers(0, 256, 300, dtype=np.uint8).tobytes()):
        with pytest.raises(msgs.MessageError, match="CustomMsg"):
            msgs.decode(junk, CUSTOM_MSG)  # never any other exception


def test_deskew_straightens_a_wall_scanned_while_turning():
    """A wall at x = 2 m in the frame at the scan's end, swept over 100 ms while the robot turns at
    1 rad/s and drives at 0.2 m/s: the raw points bend by up to 5.7 deg; deskewed, they lie on the
    wall again."""
    v, w, mount = 0.2, 1.0, (0.1, 0.0, 0.3)
    ys = np.linspace(-1.0, 1.0, 201)
    t = np.linspace(-0.1, 0.0, ys.size)  # seconds before the reference (the scan's end)
    wall_ref = (
        np.stack([np.full_like(ys, 2.0), ys, np.zeros_like(ys)], axis=1) - mount
    )  # sensor frame at t_ref
    # Where each point appeared in the sensor frame at its own time: the inverse of deskew's motion.
    raw = np.empty_like(wall_ref)
    for k in range(ys.size):
        th = w * t[k]
        dx, dy = v * math.sin(th) / w, v * (1 - math.cos(th)) / w
        p = wall_ref[k] + mount
        q = np.array([p[0] - dx, p[1] - dy])
        c, s = math.cos(-th), math.sin(-th)
        raw[k] = [c * q[0] - s * q[1] - mount[0], s * q[0] + c * q[1] - mount[1], p[2] - mount[2]]
    assert np.ptp(raw[:, 0] + mount[0]) > 0.1  # smeared: not a straight wall
    fixed = deskew(raw, t, 0.0, v, w, mount)
    assert np.allclose(fixed, wall_ref, atol=1e-9)
    assert np.allclose(deskew(raw, t, 0.0, 0.0, 0.0, mount), raw)  # standing still: nothing moves


def test_the_controller_reads_custom_msg_scans_deskewed():
    """lidar_format livox_custom: the controller's obstacles are the scan's points moved to the
    scan's end with the EKF's twist (and its PointCloud2 input is not subscribed then)."""
    from bridge.node import NodeRuntime
    from bridge.transport import NO_TAG, LocalBus
    from policies.nodes import ControllerNode

    node = ControllerNode(lidar_format="livox_custom", lidar_mount_xyz=[0.1, 0.0, 0.3])
    assert next(i for i in node.inputs if i.name == "livox/lidar").msgtype == CUSTOM_MSG
    bus = LocalBus()
    rt = NodeRuntime(node, bus.transport(), lockstep=False)
    try:
        for k in range(10):  # odometry: turning at 0.8 rad/s, driving at 0.2 m/s
            t = 10.0 + 0.05 * k
            bus.deliver(
                "scout/odom", msgs.serialize(msgs.odometry(t, 0, 0, 0.8 * 0.05 * k, 0.2, 0.8)), NO_TAG
            )
            rt.poll_realtime(t)
        ys = np.linspace(-1, 1, 50)
        xyz = np.stack([np.full_like(ys, 2.0), ys, np.zeros_like(ys)], axis=1).astype(np.float32)
        offsets = np.linspace(0, 100_000_000, ys.size).astype(np.int64)
        _, data = _custom_msg(xyz, offsets, stamp=10.45)
        bus.deliver("scout/livox/lidar", data, NO_TAG)
        rt.poll_realtime(10.5)
        got = node._obstacles(rt.io)
        v, w = node.ekf.velocity
        assert abs(w) > 0.3  # the EKF sees the turn
        t = offsets * 1e-9
        want = deskew(xyz, t, t.max(), v, w, (0.1, 0.0, 0.3))[:, :2] + [0.1, 0.0]
        assert got is not None and np.allclose(got, want)
        assert not np.allclose(got, xyz[:, :2] + [0.1, 0.0], atol=0.01)  # it did move them
    finally:
        rt.shutdown()
    with pytest.raises(ValueError, match="lidar_format"):
        ControllerNode(lidar_format="pcl")
