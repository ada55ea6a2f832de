"""MCAP recording: byte-exact CDR round trip, ros2msg schemas, survival of SIGKILL."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from bridge.record import (
    McapRecorder,
    channel_sizes,
    format_channel_sizes,
    mcap_info,
    normalize_msgtype,
    read_mcap,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def store():
    return get_typestore(Stores.ROS2_HUMBLE)


def _samples(store, rng: np.random.Generator) -> list[tuple[str, str, bytes]]:
    """A few real message types with non-trivial content, serialized to CDR."""
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=12, nanosec=345)
    header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="camera_color_optical_frame")
    img = T["sensor_msgs/msg/Image"](
        header=header,
        height=4,
        width=5,
        encoding="rgb8",
        is_bigendian=0,
        step=15,
        data=rng.integers(0, 256, 60, dtype=np.uint8),
    )
    V3 = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](linear=V3(0.3, 0.0, 0.0), angular=V3(0.0, 0.0, -0.25))
    P, Q = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    pose = T["geometry_msgs/msg/Pose"](position=P(1.0, 2.0, 0.0), orientation=Q(0.0, 0.0, 0.38, 0.92))
    cov = rng.normal(size=36)
    odom = T["nav_msgs/msg/Odometry"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov[::-1].copy()),
    )
    path = T["nav_msgs/msg/Path"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link"),
        poses=[T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose) for _ in range(3)],
    )
    clock = T["rosgraph_msgs/msg/Clock"](clock=stamp)
    msgs = [
        ("scout/camera/color/image_raw", "sensor_msgs/msg/Image", img),
        ("scout/cmd_vel", "geometry_msgs/msg/Twist", twist),
        ("scout/odom", "nav_msgs/msg/Odometry", odom),
        ("scout/dock/plan", "nav_msgs/msg/Path", path),
        ("sim/clock", "rosgraph_msgs/msg/Clock", clock),
    ]
    return [(k, t, bytes(store.serialize_cdr(m, t))) for k, t, m in msgs]


def test_round_trip_is_byte_exact_and_decodable(tmp_path, store):
    rng = np.random.default_rng(0)
    samples = _samples(store, rng)
    out = tmp_path / "ep.mcap"
    with McapRecorder(out, typestore=store, chunk_size=4096) as rec:
        for i in range(40):
            k, t, b = samples[i % len(samples)]
            rec.write(k, t, b, log_time_ns=1_000_000 * i, publish_time_ns=1_000_000 * i + 5)
    back = list(read_mcap(out))
    assert len(back) == 40
    for i, m in enumerate(back):
        k, t, b = samples[i % len(samples)]
        assert m.topic == "/" + k and m.msgtype == t and m.data == b and m.log_time_ns == 1_000_000 * i
    # the bytes decode to the same message (not just equal blobs)
    odom = store.deserialize_cdr(back[2].data, "nav_msgs/msg/Odometry")
    assert odom.child_frame_id == "base_link" and odom.pose.pose.position.y == 2.0
    # filter by Zenoh key or ROS name
    assert {m.topic for m in read_mcap(out, topics=["scout/cmd_vel", "/sim/clock"])} == {
        "/scout/cmd_vel",
        "/sim/clock",
    }


def test_schemas_are_ros2msg_with_full_definitions(tmp_path, store):
    samples = _samples(store, np.random.default_rng(1))
    out = tmp_path / "s.mcap"
    with McapRecorder(out, typestore=store) as rec:
        for i, (k, t, b) in enumerate(samples):
            rec.write(k, t, b, log_time_ns=i)
    # read with the mcap library's own indexed reader: the summary must be complete
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert summary.statistics.message_count == len(samples)
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert {c.topic for c in summary.channels.values()} == {"/" + k for k, _, _ in samples}
    assert set(schemas) == {t for _, t, _ in samples}
    for s in schemas.values():
        assert s.encoding == "ros2msg"
    odom_def = schemas["nav_msgs/msg/Odometry"].data.decode()
    assert odom_def.startswith("std_msgs/Header header\n") or "Header header" in odom_def.splitlines()[0]
    assert "string child_frame_id" in odom_def
    # dependencies are included as rosbag2 writes them
    assert "\nMSG: geometry_msgs/PoseWithCovariance\n" in odom_def
    assert "float64[36] covariance" in odom_def
    assert "=" * 80 + "\nMSG: builtin_interfaces/Time" in odom_def
    img_def = schemas["sensor_msgs/msg/Image"].data.decode()
    assert "uint8[] data" in img_def and "string encoding" in img_def


def test_custom_message_types_are_recordable(tmp_path):
    store = get_typestore(Stores.ROS2_HUMBLE)
    msgdef = "std_msgs/Header header\nstring state\nfloat32 progress\nuint8 ATTEMPT=1\n"
    store.register(get_types_from_msg(msgdef, "cosim_msgs/msg/DockStatus"))
    T = store.types
    msg = T["cosim_msgs/msg/DockStatus"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="dock"
        ),
        state="approach",
        progress=np.float32(0.5),
    )
    data = bytes(store.serialize_cdr(msg, "cosim_msgs/msg/DockStatus"))
    out = tmp_path / "c.mcap"
    with McapRecorder(out, typestore=store) as rec:
        rec.write("scout/dock/status", "cosim_msgs/DockStatus", data, log_time_ns=7)  # short form accepted
    (m,) = list(read_mcap(out))
    assert m.msgtype == "cosim_msgs/msg/DockStatus" and m.data == data
    info = mcap_info(out)
    assert "string state" in info["schemas"]["cosim_msgs/msg/DockStatus"]["data"]
    with (
        McapRecorder(tmp_path / "u.mcap", typestore=store) as rec,
        pytest.raises(ValueError, match="typestore"),
    ):
        rec.write("scout/x", "nope_msgs/msg/Missing", b"\x00\x01\x00\x00", 0)


def test_json_events_and_bad_input(tmp_path, store):
    out = tmp_path / "e.mcap"
    with McapRecorder(out, typestore=store) as rec:
        rec.write_json("sim/events", {"fault": "lighting", "at_s": 2.0}, log_time_ns=2_000_000_000)
        rec.add_metadata("scenario", {"name": "nominal", "seed": 7})
        with pytest.raises(ValueError, match="log_time_ns"):
            rec.write_json("sim/events", {}, log_time_ns=-1)
        with pytest.raises(ValueError, match="publish_time_ns"):
            rec.write("scout/cmd_vel", "geometry_msgs/msg/Twist", b"\x00\x01\x00\x00", 5, publish_time_ns=-1)
    (m,) = list(read_mcap(out))
    assert m.topic == "/sim/events" and m.data == b'{"at_s":2.0,"fault":"lighting"}'
    assert mcap_info(out)["channels"]["/sim/events"]["message_encoding"] == "json"
    with pytest.raises(ValueError, match="pkg/msg/Name"):
        normalize_msgtype("Twist")
    with pytest.raises(ValueError, match="closed"):
        rec.write("a", "geometry_msgs/msg/Twist", b"", 0)


_CHILD = textwrap.dedent(
    """
    import sys
    from rosbags.typesys import Stores, get_typestore
    from bridge.record import McapRecorder

    store = get_typestore(Stores.ROS2_HUMBLE)
    rec = McapRecorder(sys.argv[1], typestore=store, chunk_size=3000, chunk_span_ns=None)
    i = 0
    # distinct payloads so the reader's output can be checked message by message
    while rec.durable_messages < 150 or rec.message_count == rec.durable_messages:
        payload = bytes([i % 251]) * 100
        rec.write("scout/test", "std_msgs/msg/UInt8MultiArray", b"\\x00\\x01\\x00\\x00" + payload, i * 1000)
        i += 1
    # a chunk is in progress and never finished: the process is killed here
    print(rec.durable_messages, rec.message_count, flush=True)
    sys.stdin.read()
    """
)


@pytest.mark.process
def test_sigkill_leaves_every_finished_chunk_readable(tmp_path, caplog):
    out = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        cwd=REPO,
        env=env,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line, "recorder child died before reporting"
        durable, total = (int(x) for x in line.split())
        assert 150 <= durable < total  # some messages are only in the unfinished chunk
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=20) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with caplog.at_level(logging.WARNING, logger="bridge.record"):
        back = list(read_mcap(out))
    assert len(back) == durable  # exactly the finished chunks, nothing lost, nothing invented
    for i, m in enumerate(back):
        assert m.data == b"\x00\x01\x00\x00" + bytes([i % 251]) * 100 and m.log_time_ns == i * 1000
    assert any("ends early" in r.getMessage() for r in caplog.records)
    # the indexed reader of the mcap library refuses the file (no footer); ours does not
    with open(out, "rb") as fh, pytest.raises(Exception):  # noqa: B017 - any failure of the library
        list(make_reader(fh).iter_messages())


def test_channel_sizes_sum_each_topics_bytes_and_split_the_compressed_chunks(tmp_path, store):
    """The per-topic table: exact payload sums; disk shares that add up to the chunks' bytes."""
    out = tmp_path / "sizes.mcap"
    noise = np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    with McapRecorder(out, typestore=store, chunk_size=8000, chunk_span_ns=None) as rec:
        for i in range(30):
            rec.write("scout/noise", "std_msgs/msg/UInt8MultiArray", b"\x00\x01\x00\x00" + noise, i)
            rec.write("scout/zeros", "std_msgs/msg/UInt8MultiArray", bytes(3004), i)
    rows, totals = channel_sizes(out)
    by_topic = {r.topic: r for r in rows}
    assert by_topic["/scout/noise"].messages == 30 and by_topic["/scout/noise"].message_bytes == 30 * 3004
    assert by_topic["/scout/zeros"].message_bytes == 30 * 3004
    assert totals["chunks"] > 1 and totals["chunk_bytes"] < totals["chunk_uncompressed_bytes"]
    assert sum(r.disk_bytes for r in rows) <= totals["chunk_bytes"]
    assert "/scout/noise" in format_channel_sizes(rows, totals)
    # a file cut short: the finished chunks are still counted
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(out.read_bytes()[: out.stat().st_size // 2])
    rows_cut, _ = channel_sizes(cut)
    assert 0 < sum(r.messages for r in rows_cut) < 60


def test_truncated_inside_a_chunk(tmp_path, store, caplog):
    """A file cut at any byte reads to the last complete chunk before the cut."""
    out = tmp_path / "t.mcap"
    bounds = []
    with McapRecorder(out, typestore=store, chunk_size=2000, chunk_span_ns=None) as rec:
        for i in range(60):
            rec.write("scout/test", "std_msgs/msg/UInt8MultiArray", b"\x00\x01\x00\x00" + bytes([i]) * 300, i)
            bounds.append((os.path.getsize(out), rec.durable_messages))
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    for size, durable in bounds[5::7]:
        for extra in (0, 37):  # on a record boundary, and inside the next chunk
            cut.write_bytes(data[: size + extra])
            with caplog.at_level(logging.WARNING, logger="bridge.record"):
                n = sum(1 for _ in read_mcap(cut))
            assert n == durable
            # strict: the same messages, then an error naming the file instead of a warning
            got = []
            with pytest.raises(McapError, match=r"cut\.mcap.*(ends early|not a readable)"):
                got.extend(read_mcap(cut, strict=True))
            assert len(got) == durable
    assert sum(1 for _ in read_mcap(out, strict=True)) == 60  # the whole file is no error


def test_default_typestore_records_the_project_messages(tmp_path):
    """Without an explicit typestore the recorder knows every .msg under bridge/msg/."""
    msg_files = sorted((REPO / "bridge" / "msg").glob("*/msg/*.msg"))
    assert msg_files, "no .msg files under bridge/msg"
    out = tmp_path / "d.mcap"
    with McapRecorder(out) as rec:
        for i, f in enumerate(msg_files):
            rec.write("sim/x" + str(i), f"{f.parent.parent.name}/msg/{f.stem}", b"\x00\x01\x00\x00", i)
    schemas = mcap_info(out)["schemas"]
    for f in msg_files:
        text = schemas[f"{f.parent.parent.name}/msg/{f.stem}"]["data"]
        first_field = next(
            ln.split("#")[0].strip() for ln in f.read_text().splitlines() if ln.split("#")[0].strip()
        )
        assert first_field.split()[-1] in text, (f, text)


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of each top-level record after the magic."""
    import struct

    out, at = [], 8
    while at + 9 <= len(data):
        opcode, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        out.append((at, opcode, length))
        at += 9 + length
    return out


def _small_recording(tmp_path, store) -> bytes:
    out = tmp_path / "small.mcap"
    with McapRecorder(out, typestore=store, chunk_size=2000, chunk_span_ns=None) as rec:
        for i in range(20):
            rec.write("scout/test", "std_msgs/msg/UInt8MultiArray", b"\x00\x01\x00\x00" + bytes([i]) * 300, i)
    return out.read_bytes()


def test_empty_and_foreign_files_are_no_recording_either_way(tmp_path):
    from bridge.record import NotMcapError, check_mcap, mcap_info

    for name, data in (("empty.mcap", b""), ("text.mcap", b"hello\n" * 100), ("short.mcap", b"\x89MC")):
        path = tmp_path / name
        path.write_bytes(data)
        for strict in (False, True):
            with pytest.raises(NotMcapError, match=rf"{name}: (an empty file|not an MCAP recording)"):
                list(read_mcap(path, strict=strict))
        with pytest.raises(NotMcapError):
            check_mcap(path)
        with pytest.raises(NotMcapError):
            mcap_info(path)


def test_a_length_field_cannot_make_a_small_file_allocate(tmp_path, store):
    """A 7 KB file whose record claims 500 MB, or whose chunk claims to inflate to 500 MB, is read
    with bounded memory and refused, naming what it claims."""
    import struct
    import tracemalloc

    data = bytearray(_small_recording(tmp_path, store))
    chunk_at = next(at for at, op, _ in _records(bytes(data)) if op == 0x06)
    huge = 500_000_000
    lying_record = bytes(data[: chunk_at + 1]) + struct.pack("<Q", huge) + bytes(data[chunk_at + 9 :])
    lying_chunk = bytearray(data)
    struct.pack_into("<Q", lying_chunk, chunk_at + 9 + 16, huge)  # after the two message times
    for name, blob, named in (
        ("record.mcap", lying_record, "RecordLengthLimitExceeded|length|limit"),
        ("chunk.mcap", bytes(lying_chunk), f"claims {huge} bytes uncompressed"),
    ):
        path = tmp_path / name
        path.write_bytes(blob)
        assert len(blob) < 16_000
        tracemalloc.start()
        try:
            with pytest.raises(McapError, match=named):
                list(read_mcap(path, strict=True))
            list(read_mcap(path))  # lenient: what came before, then a warning; still bounded
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak < 20_000_000, f"{name}: reading took {peak} bytes"


def test_replay_and_check_plans_refuse_a_file_that_is_no_recording(tmp_path, capsys):
    from cosim.cli import main

    for data in (b"", b"not an mcap at all"):
        path = tmp_path / "x.mcap"
        path.write_bytes(data)
        assert main(["replay", str(path)]) == 2
        assert main(["check-plans", str(path), "--policy", "expert", "--out", str(tmp_path / "cp")]) == 2
        err = capsys.readouterr().err
        assert err.count("x.mcap") >= 2 and "Traceback" not in err, err
