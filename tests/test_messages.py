"""CDR round trips, zero-copy numpy conversions and receive-side validation (bridge.messages).

Byte-exact: serialize -> deserialize -> serialize gives the same bytes, for every ROS 2
type we put on the wire and every ``cosim_msgs`` type. Validation: each kind of bad
message is refused with a :class:`MessageError` whose reason names what was wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from bridge import messages as msgs
from bridge.messages import MessageError

RNG_SEED = 20240611


def _rng() -> np.random.Generator:
    return np.random.default_rng(RNG_SEED)


def sample_arrays() -> dict[str, np.ndarray]:
    rng = _rng()
    return {
        "rgb": rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
        "depth": rng.integers(0, 65535, (48, 64), dtype=np.uint16),
        "cloud": rng.normal(size=(300, 4)).astype(np.float32),
        "xy": np.cumsum(rng.normal(size=(20, 2)), axis=0),
        "yaw": rng.uniform(-math.pi, math.pi, 20),
    }


def sample_messages() -> dict[str, object]:
    """One realistic, non-trivial instance of every type, keyed by a short name."""
    rng = _rng()
    arr = sample_arrays()
    rgb, depth, cloud, xy, yaw = arr["rgb"], arr["depth"], arr["cloud"], arr["xy"], arr["yaw"]
    K = np.array([[385.2, 0.0, 321.7], [0.0, 384.9, 241.3], [0.0, 0.0, 1.0]])
    hdr = msgs.header(12.5, "base_link")
    return {
        "image_rgb8": msgs.image_from_array(rgb, 1.25, "camera_color_optical_frame"),
        "image_16uc1": msgs.image_from_array(depth, 1.25, "camera_color_optical_frame"),
        "camera_info": msgs.camera_info(
            1.25, "camera_color_optical_frame", 64, 48, K, [0.1, -0.05, 0.001, 0.002, 0]
        ),
        "pointcloud2": msgs.pointcloud_from_array(cloud, 2.0),
        "imu": msgs.imu(3.005, [0.01, -0.02, 0.3], [0.1, 0.2, 9.81], gyro_var=1e-5, accel_var=1e-3),
        "odometry": msgs.odometry(4.0, 1.5, -0.25, 0.7, 0.3, -0.1, pose_cov_diag=(1e-3,) * 6),
        "twist": msgs.twist(0.42, -0.3),
        "pose_stamped": msgs.pose_stamped(5.0, 1.0, 2.0, -1.2, "dock", z=0.05),
        "path": msgs.path_from_arrays(6.0, xy, yaw),
        "clock": msgs.clock(123.456789),
        "string": msgs.string('{"event": "planned", "ü": 1}'),
        "tick": msgs.make(
            msgs.TICK,
            tick=7,
            stamp=msgs.time_msg(0.07),
            dt=0.01,
            keys=["sim/clock", "scout/odom"],
            counts=np.array([1, 2], dtype=np.uint32),
        ),
        "tick_ack": msgs.make(
            msgs.TICK_ACK,
            node="controller",
            tick=7,
            keys=["scout/cmd_vel"],
            counts=np.array([1], dtype=np.uint32),
            step_wall_s=0.0012,
        ),
        "heartbeat": msgs.make(msgs.HEARTBEAT, node="policy", pid=4242, seq=99, wall_time=1.7e9),
        "dock_command": msgs.make(msgs.DOCK_COMMAND, header=hdr, command="start", request_id=3),
        "dock_status": msgs.make(
            msgs.DOCK_STATUS,
            header=hdr,
            request_id=3,
            phase="approach",
            result_code="",
            message="tracking",
            retries=1,
            plan_request=2,
        ),
        "sim_state": msgs.make(
            msgs.SIM_STATE,
            header=hdr,
            tick=10,
            episode=2,
            qpos=rng.normal(size=9),
            mocap_pos=rng.normal(size=6),
            mocap_quat=rng.normal(size=8),
            look_keys=["light0", "headlight"],
            look_sizes=np.array([3, 2], dtype=np.uint32),
            look_values=rng.normal(size=5),
            imu_samples=rng.normal(size=14),
        ),
        "ground_truth": msgs.make(
            msgs.GROUND_TRUTH,
            header=hdr,
            episode=1,
            robot_x=1.0,
            robot_y=2.0,
            robot_yaw=0.3,
            dock_x=0.0,
            dock_y=0.0,
            dock_yaw=math.pi,
            contact=True,
            docked=False,
            position_error_m=0.04,
            heading_error_deg=2.5,
            collisions=["wall_north", "clutter_3"],
        ),
        "episode_control": msgs.make(
            msgs.EPISODE_CONTROL,
            header=hdr,
            command="reset",
            episode=4,
            seed=2**40 + 3,
            config_json='{"scene": "study"}',
        ),
        "event": msgs.make(
            msgs.EVENT, header=hdr, source="world", kind="fault", detail_json='{"kill": "controller"}'
        ),
    }


def test_every_custom_msg_definition_is_covered():
    """A new .msg file in the repo must get a round-trip case here."""
    defined = {f"cosim_msgs/msg/{p.stem}" for p in Path(msgs.MSG_DIR).glob("cosim_msgs/msg/*.msg")}
    covered = {m.__msgtype__ for m in sample_messages().values()}
    assert defined and defined <= covered, f"no round-trip sample for {sorted(defined - covered)}"


@pytest.mark.parametrize("name", list(sample_messages()))
def test_cdr_round_trip_is_byte_exact(name):
    msg = sample_messages()[name]
    raw = msgs.serialize(msg)
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation, as rmw writes it
    back = msgs.decode(raw, msg.__msgtype__)  # deserialize + validate, as a subscriber does
    assert back.__msgtype__ == msg.__msgtype__
    assert msgs.serialize(back) == raw


def test_round_trip_preserves_values():
    s, arr = sample_messages(), sample_arrays()
    rgb = msgs.image_to_array(msgs.decode(msgs.serialize(s["image_rgb8"]), msgs.IMAGE))
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb, arr["rgb"])
    depth = msgs.image_to_array(msgs.decode(msgs.serialize(s["image_16uc1"]), msgs.IMAGE))
    assert depth.shape == (48, 64) and depth.dtype == np.uint16
    np.testing.assert_array_equal(depth, arr["depth"])
    cloud = msgs.pointcloud_to_array(msgs.decode(msgs.serialize(s["pointcloud2"]), msgs.POINTCLOUD2))
    np.testing.assert_array_equal(cloud, arr["cloud"])
    odom = msgs.decode(msgs.serialize(s["odometry"]), msgs.ODOMETRY)
    np.testing.assert_allclose(msgs.odometry_to_tuple(odom), (1.5, -0.25, 0.7, 0.3, -0.1), atol=1e-12)
    xy, yaw = msgs.path_to_arrays(msgs.decode(msgs.serialize(s["path"]), msgs.PATH))
    np.testing.assert_allclose(xy, arr["xy"], atol=1e-12)
    np.testing.assert_allclose(np.cos(yaw - arr["yaw"]), 1.0, atol=1e-12)
    assert msgs.stamp_s(msgs.decode(msgs.serialize(s["clock"]), msgs.CLOCK).clock) == pytest.approx(
        123.456789
    )


def test_image_and_cloud_conversions_are_zero_copy_views():
    rng = _rng()
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth = rng.integers(0, 10000, (480, 640), dtype=np.uint16)
    cloud = rng.normal(size=(1000, 4)).astype(np.float32)
    img, dimg, pc = (
        msgs.image_from_array(rgb, 0.0, "c"),
        msgs.image_from_array(depth, 0.0, "c"),
        msgs.pointcloud_from_array(cloud, 0.0),
    )
    assert (img.encoding, dimg.encoding, img.step, dimg.step) == ("rgb8", "16UC1", 640 * 3, 640 * 2)
    # array -> message: the data field is the array's memory
    assert (
        np.shares_memory(img.data, rgb)
        and np.shares_memory(dimg.data, depth)
        and np.shares_memory(pc.data, cloud)
    )
    # message -> array: views onto the message's bytes
    assert np.shares_memory(msgs.image_to_array(img), rgb)
    assert np.shares_memory(msgs.pointcloud_to_array(pc), cloud)
    # wire -> array: decoding does not copy the pixel or point bytes out of the payload
    for m, to_array in (
        (img, msgs.image_to_array),
        (dimg, msgs.image_to_array),
        (pc, msgs.pointcloud_to_array),
    ):
        raw = msgs.serialize(m)
        arr = to_array(msgs.decode(raw, m.__msgtype__))
        assert np.shares_memory(arr, np.frombuffer(raw, np.uint8)), m.__msgtype__
    np.testing.assert_array_equal(msgs.image_to_array(msgs.decode(msgs.serialize(dimg), msgs.IMAGE)), depth)


def test_image_with_row_padding_and_big_endian_depth():
    rng = _rng()
    depth = rng.integers(0, 65535, (5, 7), dtype=np.uint16)
    padded = np.zeros((5, 16), dtype=np.uint8)  # step 16 > 7 * 2
    padded[:, :14] = depth.astype(">u2").view(np.uint8)
    img = msgs.make(
        msgs.IMAGE,
        header=0.0,
        height=5,
        width=7,
        encoding="16UC1",
        is_bigendian=1,
        step=16,
        data=padded.reshape(-1),
    )
    np.testing.assert_array_equal(msgs.image_to_array(msgs.decode(msgs.serialize(img), msgs.IMAGE)), depth)


# --- validation ----------------------------------------------------------------------------


def _with(msg, **changes):
    """A copy of a (frozen-by-convention) message dataclass with top-level fields replaced."""
    import dataclasses

    return dataclasses.replace(msg, **changes)


def _image(**changes):
    base = msgs.image_from_array(np.zeros((4, 6, 3), np.uint8), 0.0, "c")
    return _with(base, **changes)


def _cloud_with_value(value: float):
    pts = np.ones((8, 4), np.float32)
    pts[3, 1] = value
    return msgs.pointcloud_from_array(pts, 0.0)


def _odom_nan_pose():
    m = msgs.odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m.pose.pose.position.x = math.nan
    return m


def _odom_inf_twist():
    m = msgs.odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m.twist.twist.angular.z = math.inf
    return m


def _camera_info_nan_k():
    K = np.eye(3) * [[500.0], [500.0], [1.0]]
    K[0, 2] = math.nan
    return msgs.camera_info(0.0, "c", 6, 4, K)


def _camera_info_nan_d():
    return msgs.camera_info(0.0, "c", 6, 4, np.diag([500.0, 500.0, 1.0]), [0.0, math.nan, 0.0, 0.0, 0.0])


def _path_nan():
    return msgs.path_from_arrays(0.0, np.array([[0.0, 0.0], [1.0, math.nan]]), np.zeros(2))


def _empty_cloud_huge_step():
    cloud = msgs.pointcloud_from_array(np.zeros((0, 4), np.float32), 0.0)
    return _with(cloud, point_step=2**31, row_step=0)


def _padded_float_image_with_nan():
    rows = np.zeros((3, 12), np.float32)  # 2 pixels of 4 bytes per row, then 4 bytes of padding
    rows[2, 1] = math.nan
    data = np.ascontiguousarray(rows.view(np.uint8)[:, :12]).reshape(-1)
    return msgs.make(
        msgs.IMAGE, header=0.0, height=3, width=2, encoding="32FC1", is_bigendian=0, step=12, data=data
    )


def _big_endian_float_image_with_nan():
    px = np.array([[1.0, math.nan]], dtype=">f4")
    data = px.view(np.uint8).reshape(-1).copy()
    return msgs.make(
        msgs.IMAGE, header=0.0, height=1, width=2, encoding="32FC1", is_bigendian=1, step=8, data=data
    )


def _bad_time():
    return msgs.msg_class("builtin_interfaces/msg/Time")(sec=3, nanosec=2_000_000_000)


def _odom_bad_nanosec():
    m = msgs.odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m.header.stamp = _bad_time()
    return m


PF = "sensor_msgs/msg/PointField"

BAD_MESSAGES: dict[str, tuple[Callable[[], object], str]] = {
    # image geometry and encoding
    "unknown encoding": (lambda: _image(encoding="yuv422_weird"), "encoding"),
    "encoding/data mismatch": (lambda: _image(encoding="16UC1", step=6 * 2), "step*height"),
    "step below row size": (lambda: _image(step=10), "step"),
    "height disagrees with data": (lambda: _image(height=5), "step*height"),
    "width disagrees with step": (lambda: _image(width=7), "step"),
    "empty image": (lambda: _image(height=0, step=18, data=np.zeros(0, np.uint8)), "empty"),
    "float image with NaN": (
        lambda: msgs.image_from_array(np.array([[1.0, math.nan]], np.float32), 0.0, "c"),
        "non-finite",
    ),
    # point cloud layout and values
    "cloud NaN": (lambda: _cloud_with_value(math.nan), "non-finite"),
    "cloud inf": (lambda: _cloud_with_value(-math.inf), "non-finite"),
    "cloud wrong fields": (
        lambda: _with(
            _cloud_with_value(0.0),
            fields=[msgs.make(PF, name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyzw")],
        ),
        "fields",
    ),
    "cloud float64 fields": (
        lambda: _with(
            _cloud_with_value(0.0),
            fields=[
                msgs.make(PF, name=n, offset=4 * i, datatype=8, count=1)
                for i, n in enumerate(msgs.XYZI_FIELDS)
            ],
        ),
        "fields",
    ),
    "cloud point_step": (lambda: _with(_cloud_with_value(0.0), point_step=20, row_step=160), "point_step"),
    "cloud width vs data": (lambda: _with(_cloud_with_value(0.0), width=9, row_step=144), "bytes"),
    # non-finite numbers where consumers need finite ones
    "odometry NaN pose": (_odom_nan_pose, "non-finite pose"),
    "odometry inf twist": (_odom_inf_twist, "non-finite twist"),
    "twist NaN": (lambda: msgs.twist(math.nan, 0.0), "non-finite velocity"),
    "twist inf": (lambda: msgs.twist(0.0, math.inf), "non-finite velocity"),
    "imu NaN gyro": (lambda: msgs.imu(0.0, [0.0, math.nan, 0.0], [0.0, 0.0, 9.8]), "non-finite"),
    "imu inf accel": (lambda: msgs.imu(0.0, [0.0, 0.0, 0.0], [math.inf, 0.0, 9.8]), "non-finite"),
    "camera_info NaN K": (_camera_info_nan_k, "non-finite K"),
    "camera_info NaN D": (_camera_info_nan_d, "non-finite K/D"),
    "camera_info zero focal": (lambda: msgs.camera_info(0.0, "c", 6, 4, np.zeros((3, 3))), "focal"),
    "path NaN": (_path_nan, "non-finite pose 1"),
    "pose_stamped NaN": (lambda: msgs.pose_stamped(0.0, math.nan, 0.0, 0.0, "dock"), "non-finite pose"),
    # sizes and times no real sender produces
    "cloud of no points, huge point_step": (_empty_cloud_huge_step, "point_step"),
    "float image NaN in a padded row": (_padded_float_image_with_nan, "non-finite pixels"),
    "big-endian float image NaN": (_big_endian_float_image_with_nan, "non-finite pixels"),
    "image wider than any camera": (
        lambda: msgs.image_from_array(np.zeros((1, 16385), np.uint8), 0.0, "c"),
        "image size",
    ),
    "camera_info 4G x 4G": (
        lambda: msgs.camera_info(0.0, "c", 2**32 - 1, 2**32 - 1, np.diag([500.0, 500.0, 1.0])),
        "image size",
    ),
    "odometry stamp nanosec >= 1e9": (_odom_bad_nanosec, "nanosec"),
    "clock nanosec >= 1e9": (lambda: msgs.make(msgs.CLOCK, clock=_bad_time()), "nanosec"),
}


@pytest.mark.parametrize("case", list(BAD_MESSAGES))
def test_bad_message_is_rejected_on_receive_with_a_reason(case):
    build, reason_part = BAD_MESSAGES[case]
    msg = build()
    raw = msgs.serialize(msg)  # the sender can put it on the wire; the receiver must refuse it
    with pytest.raises(MessageError) as info:
        msgs.decode(raw, msg.__msgtype__)
    err = info.value
    assert err.msgtype == msg.__msgtype__
    assert reason_part in err.reason, f"{case}: reason {err.reason!r} does not name {reason_part!r}"
    assert isinstance(err, ValueError)


def test_conversion_helpers_refuse_invalid_messages():
    with pytest.raises(MessageError, match="step"):
        msgs.image_to_array(_image(step=10))
    with pytest.raises(MessageError, match="non-finite"):
        msgs.pointcloud_to_array(_cloud_with_value(math.nan))


@pytest.mark.parametrize(
    "msgtype", [msgs.IMAGE, msgs.POINTCLOUD2, msgs.TWIST, msgs.ODOMETRY, msgs.CLOCK, msgs.TICK]
)
def test_garbage_and_truncated_bytes_are_rejected(msgtype):
    rng = _rng()
    good = msgs.serialize(
        sample_messages()[
            "image_rgb8"
            if msgtype == msgs.IMAGE
            else {
                msgs.POINTCLOUD2: "pointcloud2",
                msgs.TWIST: "twist",
                msgs.ODOMETRY: "odometry",
                msgs.CLOCK: "clock",
                msgs.TICK: "tick",
            }[msgtype]
        ]
    )
    garbage = [
        b"",
        b"\x00",
        b"\xde\xad\xbe\xef" + good[4:],  # wrong encapsulation header
        bytes(rng.integers(0, 256, 3, dtype=np.uint8)),
        good[: len(good) // 2],  # truncated
        good[:-5] if len(good) > 9 else good[:2],
        good + b"\x00" * 16,  # trailing junk beyond CDR padding
    ]
    for raw in garbage:
        with pytest.raises(MessageError) as info:
            msgs.decode(raw, msgtype)
        assert "undecodable CDR" in info.value.reason or "non-finite" in info.value.reason, raw[:16]


def test_random_bit_flips_never_escape_as_other_exceptions():
    """Whatever a corrupted payload decodes to, the receiver sees a valid message or a MessageError."""
    rng = _rng()
    s = sample_messages()
    for name in ("image_rgb8", "pointcloud2", "camera_info", "odometry", "path", "sim_state"):
        raw = bytearray(msgs.serialize(s[name]))
        for _ in range(300):
            bad = bytearray(raw)
            for pos in rng.integers(4, len(bad), rng.integers(1, 4)):
                bad[pos] = int(rng.integers(0, 256))
            try:
                m = msgs.decode(bytes(bad), s[name].__msgtype__)
            except MessageError:
                continue
            if name == "image_rgb8":
                msgs.image_to_array(m)
            elif name == "pointcloud2":
                assert np.isfinite(msgs.pointcloud_to_array(m)).all()


def test_wrong_type_and_unknown_type():
    with pytest.raises(MessageError, match="got a geometry_msgs/msg/Twist"):
        msgs.validate(msgs.twist(0.0, 0.0), msgs.ODOMETRY)
    with pytest.raises(KeyError, match="no_such_msgs/msg/Nope"):
        msgs.msg_class("no_such_msgs/msg/Nope")


def test_constructors_refuse_arrays_they_cannot_encode():
    with pytest.raises(ValueError, match="no image encoding"):
        msgs.image_from_array(np.zeros((4, 4, 3), np.float64), 0.0, "c")
    with pytest.raises(ValueError, match="N x 4"):
        msgs.pointcloud_from_array(np.zeros((4, 3), np.float32), 0.0)
    with pytest.raises(ValueError, match="path needs"):
        msgs.path_from_arrays(0.0, np.zeros((3, 2)), np.zeros(2))


def test_livox_point_layout_with_extra_fields_is_read():
    """livox_ros_driver2 (xfer_format 0) sends 26-byte points: x y z intensity tag line timestamp."""
    PF = msgs.msg_class("sensor_msgs/msg/PointField")
    n = 5
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "tag", "line", "timestamp"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "u1", "u1", "<f8"],
            "offsets": [0, 4, 8, 12, 16, 17, 18],
            "itemsize": 26,
        }
    )
    rec = np.zeros(n, dt)
    rec["x"], rec["y"], rec["z"], rec["intensity"] = np.arange(n), 2 * np.arange(n), 3.0, 50.0
    fields = [
        PF(name="x", offset=0, datatype=7, count=1),
        PF(name="y", offset=4, datatype=7, count=1),
        PF(name="z", offset=8, datatype=7, count=1),
        PF(name="intensity", offset=12, datatype=7, count=1),
        PF(name="tag", offset=16, datatype=2, count=1),
        PF(name="line", offset=17, datatype=2, count=1),
        PF(name="timestamp", offset=18, datatype=8, count=1),
    ]
    cloud = msgs.msg_class(msgs.POINTCLOUD2)(
        header=msgs.header(1.0, "livox_frame"),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=26,
        row_step=26 * n,
        data=rec.view(np.uint8).reshape(-1),
        is_dense=True,
    )
    back = msgs.decode(msgs.serialize(cloud), msgs.POINTCLOUD2)
    pts = msgs.pointcloud_to_array(back)
    assert pts.shape == (n, 4)
    np.testing.assert_array_equal(pts[:, 0], np.arange(n))
    np.testing.assert_array_equal(pts[:, 1], 2 * np.arange(n))
    assert (pts[:, 3] == 50.0).all()


@pytest.mark.parametrize(
    ("frame_id", "encoding", "shape", "dtype"),
    [
        ("camera_color_optical_frame", "rgb8", (48, 64, 3), np.uint8),
        ("c", "16UC1", (5, 7), np.uint16),
        ("", "mono8", (3, 5), np.uint8),
        ("ab", "rgb8", (1, 1, 3), np.uint8),
        ("abc", "32FC1", (2, 3), np.float32),
    ],
)
def test_fast_image_encoder_is_byte_identical_to_rosbags(frame_id, encoding, shape, dtype):
    arr = np.random.default_rng(1).integers(0, 255, shape).astype(dtype)
    msg = msgs.image_from_array(arr, 12.345678901, frame_id, encoding)
    assert msgs.serialize(msg) == bytes(msgs.typestore().serialize_cdr(msg, msgs.IMAGE))


def test_tick_codecs_are_byte_identical_to_rosbags_and_refuse_garbage():
    """The lockstep control fast path (struct codecs) against rosbags, both directions."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        counts = {
            f"k{i}/" + "é" * int(rng.integers(0, 3)) + "x" * int(rng.integers(0, 9)): int(
                rng.integers(0, 2**32)
            )
            for i in range(int(rng.integers(0, 6)))
        }
        tick, now, dt = int(rng.integers(0, 2**63)), float(rng.uniform(0, 1e5)), float(rng.uniform(0, 0.1))
        arr = np.array(list(counts.values()), dtype=np.uint32)
        ref = msgs.serialize(
            msgs.make(msgs.TICK, tick=tick, stamp=msgs.time_msg(now), dt=dt, keys=list(counts), counts=arr)
        )
        assert msgs.encode_tick(tick, now, dt, counts) == ref
        slow = msgs.decode(ref, msgs.TICK)
        fast = msgs.decode_tick(ref)
        assert (fast.tick, fast.stamp_s, fast.dt, fast.expected) == (
            tick,
            msgs.stamp_s(slow.stamp),
            dt,
            counts,
        )
        node, wall = "node" * int(rng.integers(1, 4)), float(rng.uniform(0, 1))
        ref = msgs.serialize(
            msgs.make(msgs.TICK_ACK, node=node, tick=tick, keys=list(counts), counts=arr, step_wall_s=wall)
        )
        assert msgs.encode_tick_ack(node, tick, counts, wall) == ref
        ack = msgs.decode_tick_ack(ref)
        assert (ack.node, ack.tick, ack.counts, ack.step_wall_s) == (node, tick, counts, wall)
    good = msgs.encode_tick_ack("world", 3, {"scout/odom": 1}, 0.0)
    for bad in (
        b"",
        b"\x00\x00\x00\x00" + good[4:],
        good[:-3],
        good[:12],
        b"\x00\x01\x00\x00" + b"\xff" * 40,
    ):
        with pytest.raises(MessageError):
            msgs.decode_tick_ack(bad)
    with pytest.raises(MessageError, match="dt"):
        msgs.decode_tick(msgs.encode_tick(1, 0.0, math.nan, {}))


def test_padding_of_a_float_image_may_hold_anything():
    rows = np.zeros((2, 3), np.float32)
    rows[:, 2] = math.nan  # the third float of each row is padding: step 12 > width 2 * 4
    img = msgs.make(
        msgs.IMAGE,
        header=0.0,
        height=2,
        width=2,
        encoding="32FC1",
        is_bigendian=0,
        step=12,
        data=rows.view(np.uint8).reshape(-1),
    )
    assert msgs.image_to_array(msgs.decode(msgs.serialize(img), msgs.IMAGE)).tolist() == [[0, 0], [0, 0]]


def test_a_cloud_of_no_points_decodes_to_an_empty_array():
    cloud = msgs.decode(
        msgs.serialize(msgs.pointcloud_from_array(np.zeros((0, 4), np.float32), 0.0)), msgs.POINTCLOUD2
    )
    livox_like = _with(cloud, point_step=26)
    assert msgs.pointcloud_to_array(cloud).shape == (0, 4)
    assert msgs.pointcloud_to_array(livox_like).shape == (0, 4)


def test_tick_with_nanosec_beyond_a_second_is_refused():
    import struct

    good = msgs.encode_tick(3, 0.03, 0.01, {"scout/odom": 1})
    head = bytearray(good)
    struct.pack_into("<I", head, 4 + 8 + 4, 1_500_000_000)  # after the header, tick (u64) and sec (i32)
    with pytest.raises(MessageError, match="nanosec"):
        msgs.decode_tick(bytes(head))
    assert msgs.decode_tick(good).tick == 3
