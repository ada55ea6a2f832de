"""``cosim robot``: preflight names what is missing or wrong within its timeout; bad input exits 2."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bridge import messages as msgs
from cosim.cli import main
from robots.scout_mini import LAUNCH_PATH
from runtime.robot import ROBOT_TOPICS, preflight


def test_with_nothing_publishing_every_missing_topic_is_named_within_the_timeout(zenoh_router, capsys):
    endpoint = zenoh_router.endpoint
    t0 = time.monotonic()
    status = main(["robot", "preflight", "--timeout", "1.0", "--connect", endpoint])
    elapsed = time.monotonic() - t0
    out = capsys.readouterr().out
    assert status == 1 and elapsed < 1.0 + 3.0
    for check in ROBOT_TOPICS:
        line = next(x for x in out.splitlines() if f"/scout/{check.name} " in x)
        assert line.startswith("FAIL") and "no message within 1 s" in line
    assert "FAIL  CAN state" in out and "OK    camera extrinsic" in out and "0.290, 0.000, 0.300" in out


def test_bad_input_exits_2_naming_what(tmp_path, capsys):
    assert main(["robot", "preflight", "--launch", str(tmp_path / "none.yaml")]) == 2
    assert "none.yaml: no such launch file" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("nodes:\n  - {name: base, node: x:Y, restart: sometimes}\n")
    assert main(["robot", "preflight", "--launch", str(bad)]) == 2
    assert "restart must be" in capsys.readouterr().err
    assert main(["robot", "preflight", "--timeout", "0"]) == 2
    assert "--timeout" in capsys.readouterr().err


def _publish_robot_topics(
    session,
    stop: threading.Event,
    depth_encoding: str,
    skew_s: float,
    keys: dict[str, str] | None = None,
    accel: float = 9.81,
    lidar: bytes | None = None,
) -> None:
    """Every robot topic on ``scout/<name>``, or on ``keys[name]`` (a driver with other names);
    the IMU at rest reads ``accel`` (9.81: m/s^2; 1.0: livox_ros_driver2's g)."""
    keys = keys or {}
    pubs = {c.name: session.declare_publisher(keys.get(c.name, f"scout/{c.name}")) for c in ROBOT_TOPICS}
    rgb = np.zeros((48, 64, 3), np.uint8)
    # 100 Hz on absolute deadlines, as a driver paced by its sensor: a late wake-up on a loaded
    # host is caught up, not carried into every later period (the IMU's rate check is 50 Hz).
    period_s = 0.01
    due = time.monotonic()
    k = 0
    while not stop.is_set():
        t = time.time() + skew_s
        pubs["livox/imu"].put(msgs.serialize(msgs.imu(t, np.zeros(3), np.array([0, 0, accel]))))
        pubs["odom"].put(msgs.serialize(msgs.odometry(t, 0, 0, 0, 0, 0)))
        if k % 5 == 0:
            frame = "camera_color_optical_frame"
            pubs["camera/color/image_raw"].put(msgs.serialize(msgs.image_from_array(rgb, t, frame)))
            depth = np.zeros((48, 64), np.uint16 if depth_encoding == "16UC1" else np.float32)
            pubs["camera/aligned_depth_to_color/image_raw"].put(
                msgs.serialize(msgs.image_from_array(depth, t, frame, depth_encoding))
            )
            k_ = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
            pubs["camera/color/camera_info"].put(msgs.serialize(msgs.camera_info(t, frame, 64, 48, k_)))
            cloud = msgs.pointcloud_from_array(np.ones((10, 4), np.float32), t)
            pubs["livox/lidar"].put(lidar(t) if callable(lidar) else msgs.serialize(cloud))
            state = (
                '{"vehicle_state": 0, "control_mode": 1, "estop": false, "send_errors": 0, "battery_v": 26.4}'
            )
            pubs["base/state"].put(msgs.serialize(msgs.string(state)))
        k += 1
        due += period_s
        stop.wait(max(0.0, due - time.monotonic()))


@pytest.mark.parametrize("fault", [None, "32FC1 depth", "clock 0.5 s ahead"])
def test_preflight_passes_a_healthy_robot_and_names_each_fault(zenoh_router, fault):
    endpoint, session = zenoh_router
    stop = threading.Event()
    th = threading.Thread(
        target=_publish_robot_topics,
        args=(
            session,
            stop,
            "32FC1" if fault == "32FC1 depth" else "16UC1",
            0.5 if fault and "clock" in fault else 0.0,
        ),
        daemon=True,
    )
    th.start()
    try:
        rows, status = preflight(LAUNCH_PATH, 1.5, [endpoint])
    finally:
        stop.set()
        th.join()
    failed = {r.check: r.reason for r in rows if not r.ok}
    if fault is None:
        assert status == 0 and not failed
    elif fault == "32FC1 depth":
        assert status == 1 and set(failed) == {"/scout/camera/aligned_depth_to_color/image_raw"}
        assert (
            "encoding '32FC1', expected '16UC1'" in failed["/scout/camera/aligned_depth_to_color/image_raw"]
        )
    else:
        assert status == 1 and failed and all(k.startswith("clock /") for k in failed)
        assert "ahead of this host" in failed["clock /odom"]


def test_fake_base_changes_only_the_base_nodes_bus(tmp_path):
    from runtime.launcher import LaunchError, load_launch
    from runtime.robot import bench_base

    real, bench = load_launch(LAUNCH_PATH), load_launch(LAUNCH_PATH)
    bench_base(bench, fake_base=True, can_log=tmp_path / "can0.log")
    for a, b in zip(real, bench, strict=True):
        if a.name != "base":
            assert a == b
            continue
        changed = {k for k in set(a.params) | set(b.params) if a.params.get(k) != b.params.get(k)}
        assert changed == {"interface", "fake_firmware", "frame_log", "bitrate"}
        assert b.params["interface"] == "virtual" and b.params["fake_firmware"] is True
        assert b.params["frame_log"] == str((tmp_path / "can0.log").resolve())
    with pytest.raises(LaunchError, match="ScoutBaseNode"):
        bench_base([s for s in real if s.name != "base"], fake_base=True)


def test_record_takes_a_bridges_key_prefix_off_and_up_refuses_one(zenoh_router, tmp_path, capsys):
    from bridge.record import read_mcap
    from runtime.robot import record

    endpoint, session = zenoh_router
    stop = threading.Event()

    def publish() -> None:
        plain = session.declare_publisher("scout/odom")
        prefixed = session.declare_publisher("robot7/scout/odom")
        while not stop.is_set():
            prefixed.put(msgs.serialize(msgs.odometry(time.time(), 1.0, 0, 0, 0, 0)))
            plain.put(msgs.serialize(msgs.odometry(time.time(), 2.0, 0, 0, 0, 0)))
            stop.wait(0.02)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        path = record(tmp_path, [endpoint], 1.5, prefix="robot7")
    finally:
        stop.set()
        th.join(timeout=2)
    got = [m for m in read_mcap(path)]
    assert got and {m.topic.lstrip("/") for m in got} == {"scout/odom"}
    assert {msgs.decode(m.data, msgs.ODOMETRY).pose.pose.position.x for m in got} == {
        1.0
    }  # only the prefixed
    assert main(["robot", "up", "--prefix", "robot7"]) == 2
    assert "--prefix: robot up starts its nodes on the plain keys" in capsys.readouterr().err


def test_robot_up_runs_dvdp_by_default_and_checks_a_chosen_policy_before_starting(tmp_path, capsys):
    from cosim.cli import main
    from policies.learned import SHIPPED_CHECKPOINT
    from policies.on_robot import robot_policy_params
    from runtime.launcher import load_launch
    from runtime.robot import policy_node

    launch = policy_node(load_launch(LAUNCH_PATH)).params
    assert launch["policy"] == "dvdp" and "policy_args" not in launch  # the shipped checkpoint
    assert SHIPPED_CHECKPOINT.is_file() and robot_policy_params(launch)["policy"] == "dvdp"
    chosen = robot_policy_params(launch, "dvdp", str(SHIPPED_CHECKPOINT))
    assert chosen["policy_args"]["ckpt"] == str(SHIPPED_CHECKPOINT)
    assert robot_policy_params(launch, "marker")["policy"] == "marker"
    assert {k: v for k, v in chosen.items() if k not in ("policy", "policy_args")} == {
        k: v for k, v in launch.items() if k != "policy"
    }  # nothing else of the node changes
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    for argv, named in (
        (["--policy", "nope"], "unknown policy 'nope'"),
        (["--policy", "expert"], "oracle"),
        (["--ckpt", str(tmp_path / "missing.safetensors")], "--ckpt"),
        (["--ckpt", str(broken)], "--ckpt"),
        (["--policy", "marker", "--ckpt", str(broken)], "takes no checkpoint"),
    ):
        # Refused before any process starts: no router is running here, so a start would hang or fail.
        assert main(["robot", "up", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert named in err and "Traceback" not in err, (argv, err)


def _silent_endpoint() -> str:
    """A loopback port nothing listens on."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@pytest.mark.process
def test_with_no_router_the_robot_commands_exit_2_naming_it_and_leave_nothing(tmp_path, capsys):
    from cosim.cli import main

    endpoint = _silent_endpoint()
    out = tmp_path / "rec"
    for argv in (
        ["robot", "record", "--connect", endpoint, "--out", str(out), "--duration", "1"],
        ["robot", "dock", "--connect", endpoint, "--timeout", "1"],
        ["replay", str(tmp_path / "x.mcap"), "--connect", endpoint],
    ):
        if argv[0] == "replay":
            (tmp_path / "x.mcap").write_bytes(b"\x89MCAP0\r\n")
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert f"no Zenoh router answers at {endpoint}" in err and "Traceback" not in err, err
    assert not out.exists()  # no folder, no stub MCAP


@pytest.mark.parametrize("speed", ["0", "-1", "nan", "inf"])
def test_replay_refuses_a_speed_that_is_not_a_finite_factor(tmp_path, capsys, speed):
    from cosim.cli import main

    rec = tmp_path / "x.mcap"
    rec.write_bytes(b"\x89MCAP0\r\n")
    assert main(["replay", str(rec), f"--speed={speed}"]) == 2
    assert "--speed: expected a finite factor > 0" in capsys.readouterr().err


@pytest.mark.process
def test_robot_up_prints_its_routers_endpoint_and_the_other_commands_join_it():
    """Without --connect, `robot up` hosts a router on a free loopback port and says where: the
    bench recipe's next command joins it there (preflight sees the base node's topics)."""
    import os

    from robot_bench import ROOT, RobotUp

    up = RobotUp(["--fake-base", "--policy", "marker"], {**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert up.endpoint, "".join(up.lines[-30:])
        rows, pf = up.preflight(timeout_s=2.0)
        assert rows.get("/scout/odom") == "OK" and rows.get("/scout/base/state") == "OK", pf.stdout
        assert pf.returncode == 1  # no sensors on this bench: their rows fail
    finally:
        status, _ = up.stop()
    assert status == 0


@pytest.mark.process
def test_preflight_checks_the_names_the_remaps_give_the_camera_topics(zenoh_router):
    """realsense-ros started without camera_namespace publishes /camera/camera/...: with
    --camera-topics realsense-default preflight checks those names (and robot up remaps the policy's
    inputs to them); with the launch file's names the same robot's camera rows are missing."""
    from runtime.launcher import load_launch
    from runtime.robot import CAMERA_TOPICS, apply_camera_topics, policy_node

    endpoint, session = zenoh_router
    remap = CAMERA_TOPICS["realsense-default"]
    keys = {name: target.lstrip("/") for name, target in remap.items()}
    stop = threading.Event()
    th = threading.Thread(target=_publish_robot_topics, args=(session, stop, "16UC1", 0.0, keys), daemon=True)
    th.start()
    try:
        rows, status = preflight(LAUNCH_PATH, 1.5, [endpoint], camera_topics="realsense-default")
        plain_rows, plain_status = preflight(LAUNCH_PATH, 1.5, [endpoint])
    finally:
        stop.set()
        th.join()
    by_check = {r.check: r for r in rows}
    assert status == 0, [r for r in rows if not r.ok]
    assert by_check["/camera/camera/color/image_raw"].ok
    plain = {r.check: r for r in plain_rows}
    assert plain_status == 1 and not plain["/scout/camera/color/image_raw"].ok
    assert plain["/scout/odom"].ok
    specs = load_launch(LAUNCH_PATH)
    apply_camera_topics(specs, "realsense-default")
    assert policy_node(specs).remap == remap


@pytest.mark.process
@pytest.mark.parametrize(
    "accel, ok, unit", [(9.81, True, "m/s^2"), (1.0, True, "g (livox"), (4.0, False, "neither")]
)
def test_preflight_names_the_imus_acceleration_unit(zenoh_router, accel, ok, unit):
    endpoint, session = zenoh_router
    stop = threading.Event()
    th = threading.Thread(
        target=_publish_robot_topics, args=(session, stop, "16UC1", 0.0), kwargs={"accel": accel}, daemon=True
    )
    th.start()
    try:
        rows, _ = preflight(LAUNCH_PATH, 1.0, [endpoint])
    finally:
        stop.set()
        th.join()
    row = next(r for r in rows if r.check == "IMU acceleration unit")
    assert row.ok is ok and unit in row.reason, row


@pytest.mark.process
def test_preflight_reads_the_lidar_as_the_controller_will(zenoh_router, tmp_path):
    """A controller set to livox_ros_driver2's CustomMsg (xfer_format 1): preflight checks the LiDAR
    as that type; the launch file's default (PointCloud2) rejects the same messages."""
    import yaml

    endpoint, session = zenoh_router
    ts = msgs.typestore()
    point = ts.types["livox_ros_driver2/msg/CustomPoint"]
    pts = [point(offset_time=k, x=1.0, y=0.0, z=0.0, reflectivity=1, tag=0, line=0) for k in range(10)]

    def custom(t: float) -> bytes:
        m = msgs.make(msgs.LIVOX_CUSTOM_MSG, header=t, frame_id="livox_frame", timebase=int(t * 1e9),
                      point_num=10, lidar_id=0, rsvd=np.zeros(3, np.uint8), points=pts)  # fmt: skip
        return msgs.serialize(m, msgs.LIVOX_CUSTOM_MSG)

    launch = yaml.safe_load(Path(LAUNCH_PATH).read_text())
    next(n for n in launch["nodes"] if n["name"] == "controller")["params"]["lidar_format"] = "livox_custom"
    custom_launch = tmp_path / "launch_custom.yaml"
    custom_launch.write_text(yaml.safe_dump(launch))
    stop = threading.Event()
    th = threading.Thread(
        target=_publish_robot_topics,
        args=(session, stop, "16UC1", 0.0),
        kwargs={"lidar": custom},
        daemon=True,
    )
    th.start()
    try:
        rows, _ = preflight(custom_launch, 1.5, [endpoint])
        plain, _ = preflight(LAUNCH_PATH, 1.5, [endpoint])
    finally:
        stop.set()
        th.join()
    assert next(r for r in rows if r.check == "/scout/livox/lidar").ok, rows
    row = next(r for r in plain if r.check == "/scout/livox/lidar")
    assert not row.ok and "rejected" in row.reason
