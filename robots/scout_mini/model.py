"""Build the SCOUT Mini into a MuJoCo ``MjSpec`` from :class:`ScoutMiniParams`.

Collision geometry is deliberately cheap so that the closed loop runs in real time on two cores:
one box for the chassis, one sphere per tyre touching only the ground (one contact point each,
which also gives the lateral scrubbing that makes skid-steer turning slip), and two thin boxes for
the charging plates that only collide with the dock's plates. Everything else is visual
(``contype = conaffinity = 0``).
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from . import ScoutMiniParams, camera_rotation, load_params

WHEELS = ("wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr")

# Collision bit masks shared with cosim.sim.scenes.
COL_WORLD = 1  # floor, walls, furniture, dock housing, chassis, tyres
COL_PLATE = 2  # charging plates collide only with each other
COL_GROUND = 4  # tyres touch only the ground (floor / terrain carry COL_WORLD | COL_GROUND)

VISUAL_GROUP = 2  # robot visual geoms
COLLISION_GROUP = 3  # robot collision geoms (hidden in the camera by default)


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


# MuJoCo camera frame (x right, y up, looks along -z) <-> optical frame (x right, y down, z
# forward); the matrix is its own inverse.
R_MJCAM_OPTICAL = np.diag([1.0, -1.0, -1.0])


def camera_quat(pitch: float = 0.0) -> np.ndarray:
    """Quaternion of a MuJoCo camera (looks along -z, +y up) looking along base_link +x.

    ``pitch`` > 0 tilts the view down. The optical frame is the robot description's
    (:func:`robots.scout_mini.camera_rotation`), so the simulated mount is the policy's extrinsic.
    """
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (np.array(camera_rotation(pitch)) @ R_MJCAM_OPTICAL).ravel())
    return quat


def add_robot(
    spec: mujoco.MjSpec,
    params: ScoutMiniParams | None = None,
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
) -> mujoco.MjsBody:
    """Add the robot (body ``base_link`` with free joint ``base_free``) to ``spec``'s world body.

    Adds velocity actuators ``wheel_*`` and the IMU sensors ``imu_gyro`` / ``imu_accel``.
    Returns the ``base_link`` body.
    """
    p = params or load_params()
    mat_body = spec.add_material(name="scout_body", rgba=[0.12, 0.12, 0.13, 1.0])
    mat_tyre = spec.add_material(name="scout_tyre", rgba=[0.05, 0.05, 0.05, 1.0])
    mat_plate = spec.add_material(name="scout_plate", rgba=[0.85, 0.55, 0.2, 1.0], specular=0.8)
    mat_sensor = spec.add_material(name="scout_sensor", rgba=[0.2, 0.2, 0.22, 1.0])

    base = spec.worldbody.add_body(name="base_link", pos=list(pos), quat=_yaw_quat(yaw))
    base.add_freejoint(name="base_free")
    chassis_mass = p.body_mass_kg - 4 * p.wheels_mass_kg
    if chassis_mass <= 0:
        raise ValueError(f"robot params: wheel mass {p.wheels_mass_kg} x4 exceeds body mass {p.body_mass_kg}")
    z_lo, z_hi = p.body_ground_clearance_m, p.body_height_m
    hx, hy, hz = p.body_length_m / 2, p.body_width_m / 2, (z_hi - z_lo) / 2
    base.explicitinertial = True
    base.mass = chassis_mass
    base.ipos = [0.0, 0.0, z_lo + hz]
    base.inertia = [
        chassis_mass * (4 * hy**2 + 4 * hz**2) / 12,
        chassis_mass * (4 * hx**2 + 4 * hz**2) / 12,
        chassis_mass * (4 * hx**2 + 4 * hy**2) / 12,
    ]
    # Collision hull of the whole base (wheels included in plan view).
    base.add_geom(
        name="scout_chassis",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, hz],
        pos=[0, 0, z_lo + hz],
        contype=COL_WORLD,
        conaffinity=COL_WORLD,
        group=COLLISION_GROUP,
        rgba=[1, 0, 0, 0.2],
        density=0,
    )
    # Visual shell: body between the wheels, top plate, bumpers.
    inner_hy = p.wheels_track_m / 2 - p.wheels_width_m / 2 - 0.005
    for name, size, gpos in (
        ("scout_vis_body", [hx - 0.04, inner_hy, hz], [0, 0, z_lo + hz]),
        ("scout_vis_top", [hx, hy, 0.01], [0, 0, z_hi - 0.01]),
        ("scout_vis_bumper_f", [0.02, inner_hy, 0.045], [hx - 0.02, 0, z_lo + 0.05]),
        ("scout_vis_bumper_r", [0.02, inner_hy, 0.045], [-hx + 0.02, 0, z_lo + 0.05]),
    ):
        base.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=size,
            pos=gpos,
            contype=0,
            conaffinity=0,
            group=VISUAL_GROUP,
            material="scout_body",
            density=0,
        )
    # Charging plates: thin boxes standing proud of the front bumper (no margin: a margin contact
    # would push the robot off the dock; the world measures plate distance with mj_geomDistance).
    hs = p.charging_contact_half_size_m
    for side, sign in (("l", 1.0), ("r", -1.0)):
        base.add_geom(
            name=f"robot_contact_{side}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.002, hs, hs],
            pos=[p.charging_contact_x_m, sign * p.charging_contact_y_m, p.charging_contact_z_m],
            contype=COL_PLATE,
            conaffinity=COL_PLATE,
            group=VISUAL_GROUP,
            material="scout_plate",
            density=0,
        )
    # Sensors.
    cam_pos = [p.sensors_d455_x_m, p.sensors_d455_y_m, p.sensors_d455_z_m]
    cq = camera_quat(p.sensors_d455_pitch_rad).tolist()
    base.add_camera(name="d455_color", pos=cam_pos, quat=cq, fovy=p.sensors_d455_color_fovy_deg)
    base.add_site(
        name="d455_depth",
        pos=[cam_pos[0], cam_pos[1] + p.sensors_d455_depth_offset_y_m, cam_pos[2]],
        quat=cq,
        size=[0.005, 0.005, 0.005],
        group=4,
    )
    base.add_geom(
        name="scout_vis_d455",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.013, 0.062, 0.0145],
        pos=[cam_pos[0] - 0.015, cam_pos[1] + 0.0, cam_pos[2]],
        contype=0,
        conaffinity=0,
        group=VISUAL_GROUP,
        material="scout_sensor",
        density=0,
    )
    lidar_pos = [p.sensors_mid360_x_m, p.sensors_mid360_y_m, p.sensors_mid360_z_m]
    base.add_site(name="mid360", pos=lidar_pos, size=[0.005, 0.005, 0.005], group=4)
    base.add_geom(
        name="scout_vis_mid360",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.0325, 0.0325, 0.03],
        pos=[lidar_pos[0], lidar_pos[1], lidar_pos[2] - 0.03],
        contype=0,
        conaffinity=0,
        group=VISUAL_GROUP,
        material="scout_sensor",
        density=0,
    )
    imu_pos = [
        lidar_pos[0] + p.sensors_imu_offset_x_m,
        lidar_pos[1] + p.sensors_imu_offset_y_m,
        lidar_pos[2] + p.sensors_imu_offset_z_m,
    ]
    base.add_site(name="imu", pos=imu_pos, size=[0.005, 0.005, 0.005], group=4)

    # Wheels: hinge about base y; positive rotation drives the robot forward.
    r, w, m = p.wheels_radius_m, p.wheels_width_m, p.wheels_mass_kg
    for name, (wx, wy, wz) in p.wheel_positions.items():
        wb = base.add_body(name=name, pos=[wx, wy, wz])
        wb.explicitinertial = True
        wb.mass = m
        wb.inertia = [m * (3 * r**2 + w**2) / 12, m * r**2 / 2, m * (3 * r**2 + w**2) / 12]
        wb.add_joint(
            name=name,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 1, 0],
            armature=p.wheels_armature_kgm2,
            damping=0.0,
        )
        wb.add_geom(
            name=f"{name}_tyre",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[r + p.wheels_static_deflection_m / 2, 0, 0],
            contype=COL_GROUND,
            conaffinity=COL_GROUND,
            condim=3,
            priority=1,
            friction=[p.wheels_friction, 0.005, 0.0001],
            solref=[p.wheels_solref_timeconst_s, p.wheels_solref_dampratio],
            group=COLLISION_GROUP,
            rgba=[1, 0, 0, 0.2],
            density=0,
        )
        wb.add_geom(
            name=f"{name}_vis",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[r, w / 2, 0],
            quat=[math.sqrt(0.5), math.sqrt(0.5), 0, 0],
            contype=0,
            conaffinity=0,
            group=VISUAL_GROUP,
            material="scout_tyre",
            density=0,
        )
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=p.motion_wheel_velocity_gain_nms)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-p.motion_wheel_torque_limit_nm, p.motion_wheel_torque_limit_nm]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-1.05 * p.max_wheel_speed_radps, 1.05 * p.max_wheel_speed_radps]
    del mat_body, mat_tyre, mat_plate, mat_sensor

    spec.add_sensor(
        name="imu_gyro", type=mujoco.mjtSensor.mjSENS_GYRO, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu"
    )
    spec.add_sensor(
        name="imu_accel",
        type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="imu",
    )
    return base


def configure_options(spec: mujoco.MjSpec, timestep: float = 0.002) -> None:
    """Physics options shared by every world: implicit-fast integration keeps the stiff wheel
    velocity loops stable at a 2 ms step."""
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL


def build_robot_spec(params: ScoutMiniParams | None = None, timestep: float = 0.002) -> mujoco.MjSpec:
    """The robot alone on a flat floor (for model tests and the generated MJCF)."""
    spec = mujoco.MjSpec()
    spec.modelname = "scout_mini"
    configure_options(spec, timestep)
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[20, 20, 0.1],
        contype=COL_WORLD | COL_GROUND,
        conaffinity=COL_WORLD | COL_GROUND,
        rgba=[0.6, 0.6, 0.6, 1],
    )
    spec.worldbody.add_light(name="sun", pos=[0, 0, 5], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    add_robot(spec, params)
    return spec


def write_mjcf(path: Path | str, params: ScoutMiniParams | None = None) -> Path:
    """Write the generated robot MJCF (the XML is an output of the params, never edited by hand)."""
    spec = build_robot_spec(params)
    spec.compile()
    out = Path(path)
    out.write_text(spec.to_xml(), encoding="utf-8")
    return out


if __name__ == "__main__":  # pragma: no cover - convenience
    import sys

    print(write_mjcf(sys.argv[1] if len(sys.argv) > 1 else "scout_mini.xml"))
