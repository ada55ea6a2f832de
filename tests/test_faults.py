"""Fault injectors: each fault changes what it should at at_s, restores it exactly, composes, is seeded."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest

from cosim.faults import FaultEvent, SensorFaults, WorldFaults, apply_render_state_extra, render_state_extra
from cosim.scenario import parse_scenario
from cosim.sim.scenes import build_scene
from cosim.sim.sensors import D455, D455Config, D455Imperfections, ImuConfig, ImuModel, Mid360, Mid360Config
from cosim.sim.world import World

SCENE = ("living_room", 3, {"textures": True, "lighting": True, "clutter": 0})
DT = 0.05


def faults(yaml_list: str):
    return parse_scenario(f"name: t\nfaults:\n{yaml_list}").faults


def make_world(scene=SCENE) -> World:
    w = World(build_scene(*scene))
    w.reset()
    return w


class Camera:
    """A sensor-process copy of the scene, fed through render_state like the real camera node."""

    def __init__(self, scene=SCENE, imperfections: D455Imperfections | None = None, seed: int = 0):
        self.build = build_scene(*scene)
        self.data = mujoco.MjData(self.build.model)
        imp = imperfections or D455Imperfections(enabled=False)
        self.cam = D455(
            self.build.model, self.data, D455Config(width=160, height=120, imperfections=imp), rng=seed
        )

    def sync(self, world: World) -> None:
        extra = render_state_extra(world.model)
        World.apply_render_state(self.build.model, self.data, {**world.render_state(), **extra})
        apply_render_state_extra(self.build.model, self.data, extra)

    def color(self, world: World) -> np.ndarray:
        self.sync(world)
        return self.cam.render_clean_color().astype(np.float64)

    def segmentation(self, world: World) -> np.ndarray:
        self.sync(world)
        self.cam._update_scene()  # kinematics of the camera's model copy
        with mujoco.Renderer(self.build.model, self.cam.H, self.cam.W) as r:
            r.update_scene(self.data, camera=self.cam.cam_id)
            r.enable_segmentation_rendering()
            return r.render()


def run(world: World, wf: WorldFaults, t_end: float, v: float = 0.0, t0: float = 0.0) -> list[FaultEvent]:
    events = []
    n = int(round((t_end - t0) / DT))
    for i in range(n):
        world.set_cmd(v, 0.0)
        world.step(DT)
        events += wf.apply(t0 + (i + 1) * DT)
    return events


# ------------------------------------------------------------------------------------------ odometry


def test_yaw_rate_bias_gives_heading_drift_bias_times_duration_and_restores():
    w = make_world()
    base = w.odom_error
    wf = WorldFaults(
        faults("  - {at_s: 1.0, duration_s: 2.0, odometry: {yaw_rate_bias_dps: 3.0}}"),
        w,
        np.random.default_rng(0),
    )
    assert wf.apply(0.0) == []
    run(w, wf, 0.95)
    assert w.odom_error == base
    yaw_before = wf.odometry().yaw
    ev = run(w, wf, 4.0, t0=0.95)
    assert [(e.kind, e.phase, e.t_s) for e in ev] == [("odometry", "start", 1.0), ("odometry", "end", 3.0)]
    assert w.odom_error == base  # restored exactly
    gt = w.ground_truth()
    drift = wf.odometry().yaw - yaw_before
    # standing still: heading error = bias * duration (the physics step quantizes the window slightly)
    assert drift == pytest.approx(math.radians(3.0) * 2.0, rel=0.03)
    assert abs(gt.yaw - w.build.info["default_start"][2]) < math.radians(0.2)


def test_wheel_scale_errors_compose_multiplicatively_and_overreport_distance():
    w = make_world()
    spec = """  - {at_s: 0.0, odometry: {wheel_scale_error: 0.05}}
  - {at_s: 0.0, odometry: {wheel_scale_error: 0.02}}"""
    wf = WorldFaults(faults(spec), w, np.random.default_rng(0))
    wf.apply(0.0)
    e = w.odom_error
    assert 1 + e.left_scale_error == pytest.approx(1.05 * 1.02)
    assert 1 + e.right_scale_error == pytest.approx(1.05 * 1.02)
    g0 = w.ground_truth()
    run(w, wf, 2.5, v=0.3)
    g1 = w.ground_truth()
    o = wf.odometry()
    true_d = math.hypot(g1.x - g0.x, g1.y - g0.y)
    assert true_d > 0.4
    assert math.hypot(o.x, o.y) / true_d == pytest.approx(1.05 * 1.02, abs=0.01)


def test_slip_bursts_overreport_motion_are_seeded_and_logged():
    spec = (
        "  - {at_s: 0.0, duration_s: 3.0, odometry: "
        "{slip_rate_hz: 2.0, slip_duration_s: 0.3, slip_fraction: 0.5}}"
    )

    def one(seed):
        w = make_world()
        wf = WorldFaults(faults(spec), w, np.random.default_rng(seed))
        wf.apply(0.0)
        g0 = w.ground_truth()
        ev = run(w, wf, 3.0, v=0.3)
        g1 = w.ground_truth()
        o = wf.odometry()
        return ev, math.hypot(o.x, o.y) / math.hypot(g1.x - g0.x, g1.y - g0.y), w

    ev, ratio, w = one(5)
    bursts = [e for e in ev if "slip_burst" in e.detail and e.phase == "start"]
    assert len(bursts) >= 2
    assert ratio > 1.05  # the odometry counted wheel motion that was not realised
    assert w.odom_error == World(w.build).odom_error  # zero again after the fault
    ev2, ratio2, _ = one(5)
    assert [e.to_dict() for e in ev2] == [e.to_dict() for e in ev] and ratio2 == ratio
    ev3, _, _ = one(6)
    assert [e.to_dict() for e in ev3] != [e.to_dict() for e in ev]


def test_random_walk_drift_is_seeded_and_persists_after_the_fault():
    spec = "  - {at_s: 0.5, duration_s: 1.5, odometry: {drift_xy_m_sqrt_s: 0.05, drift_yaw_deg_sqrt_s: 2.0}}"

    def one(seed):
        w = make_world()
        wf = WorldFaults(faults(spec), w, np.random.default_rng(seed))
        wf.apply(0.0)
        run(w, wf, 0.5, v=0.2)
        o, wo = wf.odometry(), w.odometry()
        assert (o.x, o.y, o.yaw) == (wo.x, wo.y, wo.yaw)  # nothing before at_s
        run(w, wf, 2.0, v=0.2, t0=0.5)
        at_end = wf.odometry()
        run(w, wf, 2.5, v=0.2, t0=2.0)
        return at_end, wf.odometry(), w.odometry()

    end_a, after_a, world_a = one(1)
    assert math.hypot(after_a.x - world_a.x, after_a.y - world_a.y) > 0.005
    assert abs(_wrap(after_a.yaw - world_a.yaw)) > 1e-4
    end_b, after_b, _ = one(1)
    assert (after_b.x, after_b.y, after_b.yaw) == (after_a.x, after_a.y, after_a.yaw)
    _, after_c, _ = one(2)
    assert (after_c.x, after_c.y) != (after_a.x, after_a.y)


def test_drift_error_stays_after_the_fault_and_rotates_later_motion():
    w = make_world()
    spec = "  - {at_s: 0.0, duration_s: 1.0, odometry: {drift_yaw_deg_sqrt_s: 10.0}}"
    wf = WorldFaults(faults(spec), w, np.random.default_rng(4))
    wf.apply(0.0)
    run(w, wf, 1.0, v=0.2)
    o, wo = wf.odometry(), w.odometry()
    err = _mul((o.x, o.y, o.yaw), _inv((wo.x, wo.y, wo.yaw)))  # out = E * W
    assert abs(err[2]) > math.radians(0.5)
    run(w, wf, 3.0, v=0.3, t0=1.0)
    o, wo = wf.odometry(), w.odometry()
    assert (o.x, o.y, o.yaw) == pytest.approx(_mul(err, (wo.x, wo.y, wo.yaw)), abs=1e-9)


def _mul(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], _wrap(a[2] + b[2]))


def _inv(a):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def test_pose_drift_gives_the_configured_believed_start_offset():
    w = make_world()
    wf = WorldFaults(
        faults("  - {at_s: 0.0, duration_s: 1.0, pose_drift: {x_m: 0.3, y_m: -0.2, yaw_deg: 10}}"),
        w,
        np.random.default_rng(0),
    )
    ev = wf.apply(0.0)
    assert ev[0].detail["offset"] == pytest.approx({"x_m": 0.3, "y_m": -0.2, "yaw_deg": 10.0})
    o = wf.odometry()
    assert (o.x, o.y, o.yaw) == pytest.approx((0.3, -0.2, math.radians(10)))
    assert wf.believed_start_offset() == pytest.approx((0.3, -0.2, math.radians(10)))
    sx, sy, syaw = wf.start_pose
    bx, by, byaw = wf.believed_start_pose_world()
    assert math.hypot(bx - sx, by - sy) == pytest.approx(math.hypot(0.3, 0.2))
    assert _wrap(byaw - syaw) == pytest.approx(math.radians(10))
    # driving forward moves the believed pose along the believed heading
    run(w, wf, 0.95, v=0.3)
    o, wo = wf.odometry(), w.odometry()
    assert wo.x > 0.1
    assert o.x - 0.3 == pytest.approx(
        wo.x * math.cos(math.radians(10)) - wo.y * math.sin(math.radians(10)), abs=1e-9
    )
    run(w, wf, 1.05, t0=0.95)
    o, wo = wf.odometry(), w.odometry()
    assert (o.x, o.y, o.yaw) == (wo.x, wo.y, wo.yaw)  # restored exactly
    assert wf.believed_start_offset() == (0.0, 0.0, 0.0)


def test_pose_drift_random_part_is_seeded():
    spec = "  - {at_s: 0.0, pose_drift: {position_std_m: 0.2, yaw_std_deg: 5}}"
    offs = []
    for seed in (3, 3, 4):
        w = make_world()
        wf = WorldFaults(faults(spec), w, np.random.default_rng(seed))
        wf.apply(0.0)
        offs.append(wf.believed_start_offset())
    assert offs[0] == offs[1] != offs[2]
    assert offs[0] != (0.0, 0.0, 0.0)


# ------------------------------------------------------------------------------------------ lighting


def test_lighting_intensity_colour_and_exact_restore_in_the_rendered_image():
    w = make_world()
    cam = Camera()
    spec = """  - {at_s: 0.1, duration_s: 0.2, lighting: {intensity: 0.3, ambient: 0.05}}
  - {at_s: 0.5, duration_s: 0.2, lighting: {color: [1.0, 0.5, 1.0]}}"""
    wf = WorldFaults(faults(spec), w, np.random.default_rng(0))
    wf.apply(0.0)
    clean = cam.color(w)
    wf.apply(0.1)
    dark = cam.color(w)
    assert dark.mean() < 0.5 * clean.mean()
    wf.apply(0.3)
    assert np.array_equal(cam.color(w), clean)
    wf.apply(0.5)
    cast = cam.color(w)
    m0, m1 = clean.mean(axis=(0, 1)), cast.mean(axis=(0, 1))
    assert m1[1] / m0[1] < 0.85 * min(m1[0] / m0[0], m1[2] / m0[2])  # green lost relative to R and B
    wf.apply(0.7)
    assert np.array_equal(cam.color(w), clean)


def test_lighting_direction_night_and_flicker():
    w = make_world()
    cam = Camera()
    base_dir = w.model.light_dir[0].copy()
    spec = """  - {at_s: 0.1, duration_s: 0.1, lighting: {azimuth_deg: 0, elevation_deg: 30}}
  - {at_s: 0.3, duration_s: 0.1, lighting: {night: true}}
  - {at_s: 0.5, duration_s: 1.0, lighting: {flicker_hz: 3.0, flicker_depth: 0.8}}"""
    wf = WorldFaults(faults(spec), w, np.random.default_rng(0))
    wf.apply(0.0)
    clean = cam.color(w)
    wf.apply(0.1)
    d = w.model.light_dir[0]
    dyaw = w.build.dock_pose[2]
    # light comes from the room (dock +x) at 30 deg elevation: it shines towards -x_dock and down
    assert d[2] == pytest.approx(-0.5)
    assert d[0] * math.cos(dyaw) + d[1] * math.sin(dyaw) == pytest.approx(-math.cos(math.radians(30)))
    cam.sync(w)
    assert np.allclose(cam.build.model.light_dir[0], d)  # carried to the sensor process
    wf.apply(0.3)
    assert np.array_equal(w.model.light_dir[0], base_dir)
    night = cam.color(w)
    assert night.mean() < 0.4 * clean.mean()
    means = []
    for i in range(10):
        wf.apply(0.5 + 0.05 * i)
        means.append(cam.color(w).mean())
    assert max(means) - min(means) > 0.1 * clean.mean()
    wf.apply(1.5)
    assert np.array_equal(cam.color(w), clean)


def test_infrared_tint_shifts_colour_towards_purple_in_the_camera():
    w = make_world()
    cam = Camera(imperfections=D455Imperfections(shot_noise=0.0, read_noise=0.0, motion_blur=False))
    sf = SensorFaults(
        faults("  - {at_s: 1.0, duration_s: 1.0, lighting: {ir_tint: 0.8}}"),
        cam.cam,
        None,
        None,
        np.random.default_rng(0),
    )
    cast = cam.cam.color_chain["cast"]
    before = (cast.enabled, cast.scale, cast.gains.copy(), cast.purple)
    sf.apply(0.0)
    cam.sync(w)
    img0 = cam.cam.render_color().astype(float)
    m0 = img0.mean(axis=(0, 1))
    ev = sf.apply(1.0)
    assert ev[0].kind == "lighting" and ev[0].detail["effect"] == "ir_tint"
    img1 = cam.cam.render_color().astype(float)
    m1 = img1.mean(axis=(0, 1))
    assert m1[0] / m1[1] > 1.05 * m0[0] / m0[1]
    assert m1[2] / m1[1] > 1.05 * m0[2] / m0[1]
    assert m1[1] < m0[1]  # green falls: purple, not just brighter
    # in the tinted patch (top decile of change) the cast is strong
    change = np.abs(img1 - img0).sum(axis=2)
    patch = change >= np.quantile(change, 0.9)
    r0, r1 = img0[patch].mean(axis=0), img1[patch].mean(axis=0)
    assert r1[0] / r1[1] > 1.3 * r0[0] / r0[1] and r1[2] / r1[1] > 1.3 * r0[2] / r0[1]
    sf.apply(2.0)
    assert (cast.enabled, cast.scale, cast.purple) == (before[0], before[1], before[3])
    assert np.array_equal(cast.gains, before[2])


# ------------------------------------------------------------------------------------------ objects


def _ray_geom(w: World, x: float, y: float) -> str:
    """Name of the geom hit by a vertical ray cast down onto (x, y)."""
    mujoco.mj_forward(w.model, w.data)
    gid = np.array([-1], dtype=np.int32)
    mujoco.mj_ray(w.model, w.data, np.array([x, y, 1.8]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
    return w.model.geom(int(gid[0])).name if gid[0] >= 0 else ""


def test_obstacle_appears_at_its_time_collides_and_is_removed():
    w = make_world()
    wf = WorldFaults(
        faults("  - {at_s: 0.5, duration_s: 4.0, obstacle: {path_fraction: 0.35, size_m: [0.3, 0.6, 0.5]}}"),
        w,
        np.random.default_rng(0),
    )
    sx, sy, _ = wf.start_pose
    ox, oy, _ = w.build.dock_pose
    px, py = sx + 0.35 * (ox - sx), sy + 0.35 * (oy - sy)
    pos0 = w.data.mocap_pos.copy()
    wf.apply(0.0)
    assert _ray_geom(w, px, py).startswith("floor")
    ev = run(w, wf, 0.5)
    assert ev[0].phase == "start" and ev[0].detail["body"] == "obstacle_0"
    assert _ray_geom(w, px, py) == "obstacle_0"
    assert ev[0].detail["x"] == pytest.approx(px) and ev[0].detail["z"] == pytest.approx(0.25)
    run(w, wf, 4.0, v=0.3, t0=0.5)  # drive into it
    assert any(c.category == "obstacle" for c in w.collisions())
    run(w, wf, 4.6, t0=4.0)
    assert np.array_equal(w.data.mocap_pos, pos0)
    assert not _ray_geom(w, px, py).startswith("obstacle")


def test_moving_cylinder_obstacle_moves_along_its_velocity():
    w = make_world()
    cam = Camera()
    wf = WorldFaults(
        faults(
            "  - {at_s: 0.0, duration_s: 2.0, obstacle: {shape: cylinder, x_m: 1.0, y_m: -0.8, "
            "size_m: [0.3, 0, 0.4], velocity_mps: [0.0, 0.5]}}"
        ),
        w,
        np.random.default_rng(0),
    )
    ev = wf.apply(0.0)
    gid = w.model.geom("obstacle_0").id
    assert w.model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_CYLINDER
    x0, y0 = ev[0].detail["x"], ev[0].detail["y"]
    assert (x0, y0) == pytest.approx(w.build.dock_frame_point(1.0, -0.8))
    wf.apply(1.0)
    mid = w.model.body_mocapid[w.model.geom_bodyid[gid]]
    moved = w.data.mocap_pos[mid][:2] - (x0, y0)
    assert moved == pytest.approx(
        0.5 * np.array(w.build.dock_frame_point(0.0, 1.0))
        - 0.5 * np.array(w.build.dock_frame_point(0.0, 0.0))
    )
    cam.sync(w)
    assert cam.build.model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_CYLINDER  # sensor process sees the shape
    wf.apply(2.0)
    assert w.model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_BOX


def test_occlusion_hides_about_the_requested_part_of_the_dock_tag():
    w = make_world()
    cam = Camera()
    wf = WorldFaults(
        faults("  - {at_s: 0.2, duration_s: 0.2, occlusion: {covers: 0.5, side: left, distance_m: 0.4}}"),
        w,
        np.random.default_rng(0),
    )
    tag = w.model.geom("dock_tag").id
    wf.apply(0.0)
    seg = cam.segmentation(w)
    tag_px = seg[..., 0] == tag
    full = int(tag_px.sum())
    assert full > 30
    wf.apply(0.2)
    seg2 = cam.segmentation(w)
    visible = int((seg2[..., 0] == tag).sum())
    # the dock face half on the robot's left (image left) is hidden; the centred tag loses its left half
    assert 0.3 < visible / full < 0.7
    cols = np.nonzero(tag_px.any(axis=0))[0]
    cols2 = np.nonzero((seg2[..., 0] == tag).any(axis=0))[0]
    assert cols2.min() > cols.min() + 2 and abs(cols2.max() - cols.max()) <= 1
    wf.apply(0.4)
    assert int((cam.segmentation(w)[..., 0] == tag).sum()) == full


def test_too_many_simultaneous_obstacles_is_an_error_naming_the_line():
    spec = "\n".join(f"  - {{at_s: 0, obstacle: {{x_m: {1 + i * 0.5}, y_m: 0}}}}" for i in range(5))
    w = make_world()
    with pytest.raises(ValueError, match=r"faults\[4\] \(obstacle, line 7\).*obstacle_0"):
        WorldFaults(faults(spec), w, np.random.default_rng(0))
    # non-overlapping ones share the bodies
    spec = "\n".join(f"  - {{at_s: {i}, duration_s: 1, obstacle: {{x_m: 1.5, y_m: 0}}}}" for i in range(6))
    WorldFaults(faults(spec), w, np.random.default_rng(0))


def test_time_going_back_is_an_error():
    w = make_world()
    wf = WorldFaults(faults("  - {at_s: 0, lighting: {intensity: 0.5}}"), w, np.random.default_rng(0))
    wf.apply(1.0)
    with pytest.raises(ValueError, match="went back"):
        wf.apply(0.5)
    wf.finish()
    assert np.array_equal(w.model.light_diffuse, World(build_scene(*SCENE)).model.light_diffuse)


def test_finish_restores_the_world_for_the_next_episode():
    w = make_world()
    light = w.model.light_diffuse.copy()
    mocap = w.data.mocap_pos.copy()
    spec = """  - {at_s: 0, lighting: {intensity: 0.5, night: true}}
  - {at_s: 0, obstacle: {x_m: 1.5, y_m: 0.5}}
  - {at_s: 0, occlusion: {}}
  - {at_s: 0, odometry: {yaw_rate_bias_dps: 1}}"""
    wf = WorldFaults(faults(spec), w, np.random.default_rng(0))
    wf.apply(0.0)
    assert not np.array_equal(w.model.light_diffuse, light)
    ev = wf.finish(3.0)
    assert sorted(e.kind for e in ev) == ["lighting", "obstacle", "occlusion", "odometry"]
    assert all(e.phase == "end" and e.t_s == 3.0 for e in ev)
    assert np.array_equal(w.model.light_diffuse, light) and np.array_equal(w.data.mocap_pos, mocap)
    assert w.odom_error == World(w.build).odom_error


# ------------------------------------------------------------------------------------------ sensors


def test_depth_noise_scale_and_dropout_change_the_measured_depth_and_restore():
    w = make_world()
    imp = D455Imperfections(
        depth_range=False,
        occlusion=False,
        ir_dropout_rate=0.0,
        motion_blur=False,
        shot_noise=0.0,
        read_noise=0.0,
    )
    cam = Camera(imperfections=imp)
    cam.sync(w)
    c = cam.cam
    sf = SensorFaults(
        faults("  - {at_s: 1.0, duration_s: 1.0, depth: {noise_scale: 3.0, dropout: 0.2, max_range_m: 2.5}}"),
        c,
        None,
        None,
        np.random.default_rng(0),
    )
    state = (c.depth_chain["noise"].scale, c.depth_chain["ir_dropout"].enabled, c.depth_chain["range"].max_m)
    clean = c.render_clean_depth()
    valid = clean > 0

    def err_std():
        z = c.render_aligned_depth_m()
        ok = valid & (z > 0)
        rel = (z[ok] - clean[ok]) / clean[ok] ** 2  # sigma_z / z^2 is constant in the model
        return float(np.std(rel)), float((z[valid] == 0).mean()), float(z.max())

    sf.apply(0.0)
    s0, drop0, _ = err_std()
    sf.apply(1.0)
    s1, drop1, zmax = err_std()
    assert s1 / s0 == pytest.approx(3.0, rel=0.15)
    assert drop1 - drop0 == pytest.approx(0.2, abs=0.08)
    assert zmax <= 2.5
    sf.apply(2.0)
    assert (
        c.depth_chain["noise"].scale,
        c.depth_chain["ir_dropout"].enabled,
        c.depth_chain["range"].max_m,
    ) == state


def test_camera_switch_noise_and_frame_drop():
    cam = Camera(imperfections=D455Imperfections())
    c = cam.cam
    spec = """  - {at_s: 1.0, duration_s: 1.0, camera: {enabled: false}}
  - {at_s: 3.0, duration_s: 1.0, camera: {noise_scale: 4.0, frame_drop: 0.5, exposure_gain: 1.5}}
  - {at_s: 3.0, duration_s: 1.0, camera: {noise_scale: 2.0, frame_drop: 0.5}}"""
    sf = SensorFaults(faults(spec), c, None, None, np.random.default_rng(0))
    sf.apply(0.0)
    assert c.config.enable_color
    sf.apply(1.0)
    assert not c.config.enable_color
    sf.apply(2.0)
    assert c.config.enable_color
    noise0 = c.color_chain["sensor"].scale
    sf.apply(3.0)
    assert c.color_chain["sensor"].scale == pytest.approx(noise0 * 8.0)  # multiplicative
    assert c.color_drop.prob == pytest.approx(0.75)  # independent drops
    assert c.color_chain["exposure"].gain == pytest.approx(1.5) and c.color_chain["exposure"].active
    sf.apply(4.0)
    assert c.color_chain["sensor"].scale == noise0 and c.color_drop.prob == 0.0
    assert not c.color_chain["exposure"].enabled


def test_lidar_dropout_reduces_point_count_by_the_fraction_and_max_range_clips():
    w = make_world()
    b = build_scene(*SCENE)
    d = mujoco.MjData(b.model)
    World.apply_render_state(b.model, d, w.render_state())
    lid = Mid360(b.model, d, Mid360Config(), rng=0)
    spec = """  - {at_s: 0.1, duration_s: 0.1, lidar: {dropout: 0.3, frame_drop: 0.5}}
  - {at_s: 0.2, duration_s: 0.1, lidar: {max_range_m: 3.0}}"""
    sf = SensorFaults(faults(spec), None, lid, None, np.random.default_rng(0))
    sf.apply(0.0)
    n0 = len(lid.step(0.1))  # frame [0, 0.1) before the fault
    assert not any(sf.drop_lidar_frame() for _ in range(50))
    sf.apply(0.1)
    n1 = len(lid.step(0.2))
    assert n1 / n0 == pytest.approx(0.7, abs=0.02)
    drops = [sf.drop_lidar_frame() for _ in range(400)]
    assert np.mean(drops) == pytest.approx(0.5, abs=0.08)
    sf.apply(0.2)
    assert not lid.chain_range["dropout"].active or lid.chain_range["dropout"].rate == 0.0
    near = lid.step(0.3)
    assert 0 < len(near) < 0.9 * n0
    assert np.linalg.norm(near[:, :3], axis=1).max() <= 3.0
    sf.apply(0.3)
    assert lid.config.max_range_m == 40.0 and not sf.drop_lidar_frame()
    assert lid.chain_range["dropout"].rate == 0.0 and not lid.chain_range["dropout"].enabled  # restored
    assert len(lid.step(0.4)) == pytest.approx(n0, rel=0.02)


def test_imu_bias_adds_and_is_taken_off_noise_scale_restores():
    imu = ImuModel(ImuConfig(gyro_random_walk=0.0, accel_random_walk=0.0), rng=np.random.default_rng(0))
    spec = """  - {at_s: 1.0, duration_s: 1.0, imu: {gyro_bias_dps: [0, 0, 1.0], noise_scale: 0.0}}
  - {at_s: 1.5, duration_s: 1.0, imu: {gyro_bias_dps: [0, 0, 2.0], accel_bias_mps2: [0.1, 0, 0]}}"""
    sf = SensorFaults(faults(spec), None, None, imu, np.random.default_rng(0))
    sf.apply(0.0)
    sf.apply(1.0)
    g, _ = imu.sample(np.zeros(3), np.zeros(3))
    assert g == pytest.approx([0, 0, math.radians(1.0)], abs=1e-12)  # noise scaled to 0
    sf.apply(1.5)
    assert imu.gyro_bias == pytest.approx([0, 0, math.radians(3.0)])
    sf.apply(2.0)
    assert imu.gyro_bias == pytest.approx([0, 0, math.radians(2.0)]) and imu.noise_scale == 1.0
    sf.apply(2.5)
    assert np.array_equal(imu.gyro_bias, np.zeros(3)) and np.array_equal(imu.accel_bias, np.zeros(3))


def test_world_and_sensor_faults_are_deterministic_for_a_seed():
    spec = """  - {at_s: 0.0, odometry: {drift_xy_m_sqrt_s: 0.02, slip_rate_hz: 3.0, yaw_rate_bias_dps: 1.0}}
  - {at_s: 0.0, pose_drift: {position_std_m: 0.1}}
  - {at_s: 0.0, lighting: {flicker_hz: 2.0, flicker_depth: 0.5}}
  - {at_s: 0.2, depth: {dropout: 0.3}}"""

    def one(seed):
        w = make_world()
        wf = WorldFaults(faults(spec), w, np.random.default_rng(seed))
        cam = Camera(imperfections=D455Imperfections(), seed=1)
        sf = SensorFaults(faults(spec), cam.cam, None, None, np.random.default_rng(seed))
        events = wf.apply(0.0) + sf.apply(0.0)
        trace = []
        for i in range(30):
            w.set_cmd(0.3, 0.2)
            w.step(DT)
            t = (i + 1) * DT
            events += wf.apply(t) + sf.apply(t)
            o = wf.odometry()
            trace.append((o.x, o.y, o.yaw, float(w.model.light_diffuse[0, 0])))
        cam.sync(w)
        img = cam.cam.render_aligned_depth()
        return [e.to_dict() for e in events], trace, img

    a, b = one(11), one(11)
    assert a[0] == b[0] and a[1] == b[1] and np.array_equal(a[2], b[2])
    c = one(12)
    assert c[1] != a[1]


def test_event_records_are_plain_and_name_the_fault():
    w = make_world()
    wf = WorldFaults(
        faults("  - {at_s: 0.0, duration_s: 0.01, lighting: {intensity: 0.5}}"), w, np.random.default_rng(0)
    )
    ev = wf.apply(0.05)  # shorter than a tick: start and end in one call, no effect left
    assert [e.phase for e in ev] == ["start", "end"]
    d = ev[0].to_dict()
    assert d["kind"] == "lighting" and d["detail"]["index"] == 0 and d["detail"]["line"] == 3
    assert d["detail"]["params"]["intensity"] == 0.5
    import json

    json.dumps(d)
    with pytest.raises(ValueError, match="phase"):
        FaultEvent(0.0, "lighting", "middle")
