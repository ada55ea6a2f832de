"""SCOUT Mini model: parameters with sources, names of the internal contract, sensor frames."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from robots.scout_mini import load_hardware, load_params, load_params_raw
from robots.scout_mini.model import WHEELS, build_robot_spec


def test_every_parameter_has_a_source_and_the_xacro_errors_are_not_used():
    raw = load_params_raw()
    for section, entries in raw.items():
        for key, entry in entries.items():
            assert entry["source"].strip(), f"{section}.{key} has no source"
            assert isinstance(entry["verified"], bool), f"{section}.{key} lacks a verified flag"
    p = load_params()
    assert 22.5 <= p.body_mass_kg <= 23.5  # not the xacro's 60 kg
    assert p.wheels_radius_m < 0.12  # not SCOUT 2.0's 0.16459 m
    assert 2 * p.wheels_radius_m < p.body_height_m
    assert p.wheels_wheelbase_m == pytest.approx(0.464, abs=1e-3)
    assert p.motion_watchdog_s == 0.5
    hw = load_hardware()
    assert hw["can"]["bitrate"] == 500000 and hw["can"]["ids"]["motion_command"]["id"] == 0x111


def test_unknown_override_is_rejected_with_its_name():
    with pytest.raises(ValueError, match="wheel_radius"):
        load_params(wheel_radius=0.1)


def test_model_has_the_contract_names_and_mass():
    m = build_robot_spec().compile()
    for n in WHEELS:
        assert m.joint(n).type == mujoco.mjtJoint.mjJNT_HINGE
        assert m.actuator(n).trnid[0] == m.joint(n).id
    for site in ("d455_depth", "mid360", "imu"):
        m.site(site)
    for geom in ("robot_contact_l", "robot_contact_r"):
        m.geom(geom)
    m.camera("d455_color")
    m.sensor("imu_gyro")
    m.sensor("imu_accel")
    assert m.joint("base_free").type == mujoco.mjtJoint.mjJNT_FREE
    assert m.body_subtreemass[m.body("base_link").id] == pytest.approx(load_params().body_mass_kg)


def test_camera_looks_forward_and_depth_site_is_left_of_it():
    m = build_robot_spec().compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cam = d.cam_xmat[m.camera("d455_color").id].reshape(3, 3)
    np.testing.assert_allclose(-cam[:, 2], [1, 0, 0], atol=1e-9)  # MuJoCo cameras look along -z
    np.testing.assert_allclose(cam[:, 1], [0, 0, 1], atol=1e-9)  # +y up
    depth = d.site_xpos[m.site("d455_depth").id]
    color = d.cam_xpos[m.camera("d455_color").id]
    assert depth[1] > color[1]  # left IR imager is to the left (+y) of the colour camera
    p = load_params()
    # the charging plates are the front-most part of the robot (they face the dock with the camera)
    plate_x = d.geom_xpos[m.geom("robot_contact_l").id][0]
    assert plate_x > p.body_length_m / 2


def test_robot_rests_on_its_wheels_at_the_right_height():
    m = build_robot_spec().compile()
    d = mujoco.MjData(m)
    d.qpos[2] = 0.002
    for _ in range(1500):
        mujoco.mj_step(m, d)
    assert d.ncon == 4  # one contact per tyre, chassis clear of the floor
    assert abs(d.qpos[2]) < 0.003  # loaded tyre deflection compensated (params wheels.static_deflection_m)
    assert np.linalg.norm(d.qvel[:3]) < 2e-3  # settled (3 s)


def test_one_robot_description_for_camera_and_lidar_extrinsics():
    """params.yaml is the one source: sim mount, policy default and robot launch agree."""
    from pathlib import Path

    import yaml

    from cosim.run.graph import camera_extrinsic, simulated_camera_extrinsic
    from policies.nodes import ControllerNode, PolicyNode
    from robots.scout_mini import LAUNCH_PATH, T_base_camera, lidar_mount_xyz

    sim = np.asarray(simulated_camera_extrinsic())
    assert np.array_equal(np.asarray(camera_extrinsic()), sim)  # what `cosim run` hands the policy
    assert np.allclose(T_base_camera(), sim, atol=1e-9)
    p = load_params()
    assert sim[2, 3] == pytest.approx(p.sensors_d455_z_m) and sim[0, 3] == pytest.approx(p.sensors_d455_x_m)
    assert np.allclose(PolicyNode(policy="marker").T_base_camera, sim, atol=1e-9)
    assert ControllerNode().lidar_mount.tolist() == lidar_mount_xyz()
    # A pitched mount moves the same way in both (a tilted camera is what a real bracket may have).
    tilted = load_params(sensors_d455_pitch_rad=0.2)
    T = np.asarray(T_base_camera(tilted))
    assert T[2, 2] == pytest.approx(-np.sin(0.2)) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    # The robot launch description repeats no extrinsic (it once said z = 0.22 m beside the 0.30 m here).
    launch = yaml.safe_load(Path(LAUNCH_PATH).read_text())
    for node in launch["nodes"]:
        assert not {"T_base_camera", "lidar_mount_xyz"} & set(node.get("params", {})), node["name"]
