"""The camera-LiDAR calibration check agrees on the simulated robot and fails a perturbed extrinsic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from short_scenarios import short_expert

from bridge import messages as msgs


@pytest.fixture(scope="module")
def first_frames(tmp_path_factory):
    """Colour, aligned depth, camera_info and a LiDAR scan of a head-on start 1.5 m from the dock."""
    from bridge.transport import LocalBus
    from cosim.run.graph import run_in_process
    from cosim.scenario import load_scenario

    text = short_expert("calib", timeout_s=1.5).replace("[1.3, 1.3]", "[1.5, 1.5]")
    text = text.replace("width: 160, height: 120", "width: 640, height: 480")
    path = tmp_path_factory.mktemp("calib") / "calib.yaml"
    path.write_text(text)
    got: dict[str, bytes] = {}
    wanted = {
        "scout/camera/color/image_raw": msgs.IMAGE,
        "scout/camera/aligned_depth_to_color/image_raw": msgs.IMAGE,
        "scout/camera/color/camera_info": msgs.CAMERA_INFO,
        "scout/livox/lidar": msgs.POINTCLOUD2,
    }
    bus = LocalBus()
    bus.tap.append(lambda key, payload, tag: got.setdefault(key, bytes(payload)) if key in wanted else None)
    run_in_process(load_scenario(path), bus=bus)
    assert set(got) == set(wanted), sorted(got)
    return {k: msgs.decode(v, wanted[k]) for k, v in got.items()}


def _check(frames, T_base_camera):
    from policies.calibration import camera_lidar_agreement
    from robots.scout_mini import lidar_mount_xyz

    rgb = msgs.image_to_array(frames["scout/camera/color/image_raw"])
    depth = (
        msgs.image_to_array(frames["scout/camera/aligned_depth_to_color/image_raw"]).astype(np.float32) / 1000
    )
    K = np.asarray(frames["scout/camera/color/camera_info"].k, dtype=np.float64).reshape(3, 3)
    cloud = (
        msgs.pointcloud_to_array(frames["scout/livox/lidar"])[:, :3].astype(np.float64) + lidar_mount_xyz()
    )
    return camera_lidar_agreement(rgb, depth, K, np.asarray(T_base_camera), cloud)


def test_the_two_sensors_agree_on_the_simulated_robot(first_frames):
    from robots.scout_mini import T_base_camera

    res = _check(first_frames, T_base_camera())
    assert res.ok is True, res.detail
    assert res.camera[0] == pytest.approx(1.5, abs=0.1)  # the start: 1.5 m from the dock face


@pytest.mark.parametrize("yaw_deg, dx_m", [(5.0, 0.0), (0.0, 0.25)])
def test_a_perturbed_camera_extrinsic_fails_the_check(first_frames, yaw_deg, dx_m):
    from robots.scout_mini import T_base_camera

    T = np.asarray(T_base_camera(), dtype=np.float64).copy()
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T[:3, :3] = R @ T[:3, :3]
    T[:3, 3] = R @ T[:3, 3] + [dx_m, 0.0, 0.0]
    res = _check(first_frames, T)
    assert res.ok is False, res.detail
    assert ("deg" in res.detail and abs(res.camera[1] - res.lidar[1]) > 2.0) or abs(
        res.camera[0] - res.lidar[0]
    ) > 0.1


@pytest.mark.process
def test_cosim_robot_calibrate_on_the_topics(first_frames, zenoh_router, capsys):
    """The command on the robot's topics (the simulated frames put on a router): exit 0 when the
    sensors agree; exit 1 when nothing arrives."""
    import threading

    from cosim.cli import main

    endpoint, session = zenoh_router
    keys = {k: msgs.serialize(m) for k, m in first_frames.items()}
    pubs = {k: session.declare_publisher(k) for k in keys}
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            for k, payload in keys.items():
                pubs[k].put(payload)
            stop.wait(0.1)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        code = main(["robot", "calibrate", "--connect", endpoint, "--timeout", "5"])
    finally:
        stop.set()
        th.join()
    out = capsys.readouterr().out
    assert code == 0 and "calibrate: OK: camera" in out, out
    assert main(["robot", "calibrate", "--connect", endpoint, "--timeout", "0.5"]) == 1
    assert "nothing within 0.5 s on /scout/camera/color/image_raw" in capsys.readouterr().out
