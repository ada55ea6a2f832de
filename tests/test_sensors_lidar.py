"""MID-360 simulation: ranges on a wall, non-repetitive coverage, blind zone, self-filter,
motion distortion, intensity, determinism and exact clean signal when noise is off."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from cosim.sim.sensors.lidar import (
    Mid360,
    Mid360Config,
    Mid360Imperfections,
    ScanPattern,
    coverage,
    encode_points,
    scan_angles,
)

ROOM = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1" rgba="0.5 0.5 0.5 1"/>
    <geom name="wall_front" type="box" pos="3.05 0 2" size="0.05 4 2" rgba="0.9 0.9 0.9 1"/>
    <geom name="wall_back" type="box" pos="-3.05 0 2" size="0.05 4 2" rgba="0.1 0.1 0.1 1"/>
    <geom name="wall_left" type="box" pos="0 3.05 2" size="3 0.05 2" rgba="0.5 0.5 0.5 1"/>
    <geom name="wall_right" type="box" pos="0 -3.05 2" size="3 0.05 2" rgba="0.5 0.5 0.5 1"/>
    <geom name="ceiling" type="box" pos="0 0 4.05" size="3 3 0.05" rgba="0.5 0.5 0.5 1"/>
    {extra}
    <body name="base_link" pos="0 0 0">
      <freejoint name="base_free"/>
      <geom name="chassis" type="box" size="0.3 0.2 0.1" pos="0 0 0.2" rgba="0.2 0.2 0.2 1"/>
      <geom name="guard" type="box" size="0.02 0.1 0.1" pos="-0.3 0 0.45" rgba="0.2 0.2 0.2 1"/>
      <body name="mast" pos="0 0 0.3">
        <geom name="mast_geom" type="cylinder" size="0.03 0.05" pos="0 0 0.05"/>
        <site name="mid360" pos="0 0 0.1"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""

CLEAN = Mid360Imperfections(enabled=False)


def make(extra: str = "", seed: int = 0, **cfg) -> tuple[mujoco.MjModel, mujoco.MjData, Mid360]:
    model = mujoco.MjModel.from_xml_string(ROOM.format(extra=extra))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data, Mid360(model, data, Mid360Config(**cfg), rng=seed)


def one_frame(lidar: Mid360, t0: float = 0.0) -> np.ndarray:
    lidar.scan_slice(t0, t0 + 0.1)
    return lidar.frame()


def test_points_on_a_wall_at_the_right_range():
    _, _, lidar = make(imperfections=CLEAN)
    pts = one_frame(lidar)
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    sensor_z = 0.4
    front = pts[
        (pts[:, 0] > 2.5) & (np.abs(pts[:, 1]) < 2.0) & (pts[:, 2] > 0.1 - sensor_z) & (pts[:, 2] < 3.0)
    ]
    assert len(front) > 500
    assert np.allclose(front[:, 0], 3.0, atol=1e-4)  # the wall face is at x = 3.0
    # with the device's noise, the range error is N(0, 2 cm) for beams near the wall normal
    _, _, noisy = make(seed=1)
    pts = one_frame(noisy)
    d = pts[:, :3]
    rng_m = np.linalg.norm(d, axis=1)
    el = np.arcsin(d[:, 2] / rng_m)
    az = np.arctan2(d[:, 1], d[:, 0])
    near_normal = (np.abs(az) < np.radians(10)) & (np.abs(el) < np.radians(10)) & (d[:, 0] > 2.5)
    true = 3.0 / (np.cos(el) * np.cos(az))
    err = rng_m[near_normal] - true[near_normal]
    assert near_normal.sum() > 200
    assert abs(err.mean()) < 0.005
    assert abs(err.std() / 0.02 - 1.0) < 0.25


def test_one_frame_covers_part_of_the_fov_ten_frames_far_more():
    cfg = Mid360Config()
    az, el = scan_angles(0, 10 * cfg.points_per_frame, cfg)
    ang = np.c_[az, el]
    assert np.degrees(el.min()) >= -7.0 - 1e-9 and np.degrees(el.max()) <= 52.0 + 1e-9
    n = cfg.points_per_frame
    c1, c10 = coverage(ang[:n], cfg, 0.5), coverage(ang, cfg, 0.5)
    # measured: one frame 0.21, ten frames 0.91 of the 0.5 deg cells (the recorded Livox table in
    # mujoco-lidar: 0.21 and 0.83)
    assert 0.15 < c1 < 0.3 and c10 > 0.8 and c10 > 3.5 * c1
    # non-repetitive: the second frame's beams fall elsewhere than the first's
    c2 = coverage(ang[: 2 * n], cfg, 0.5)
    assert c2 > 1.6 * c1
    # and on a real cast in a closed room: ~20,000 points per frame, same coverage
    _, _, lidar = make(imperfections=CLEAN)
    frames = [one_frame(lidar, 0.1 * i) for i in range(10)]
    assert all(18_500 < len(f) <= 20_000 for f in frames)  # minus the guard's shadow
    r1, r10 = coverage(frames[0], cfg, 0.5), coverage(np.concatenate(frames), cfg, 0.5)
    assert r1 == pytest.approx(c1, abs=0.02)
    assert c10 - 0.07 < r10 < c10 and r10 > 3.5 * r1  # less only by the guard plate's shadow


def test_blind_zone_and_self_returns_are_dropped():
    extra = '<geom name="clutter_close" type="box" pos="0.07 0 0.45" size="0.02 0.3 0.3"/>'
    model, _, lidar = make(extra, imperfections=CLEAN)
    pts = one_frame(lidar)
    r = np.linalg.norm(pts[:, :3], axis=1)
    assert r.min() >= 0.1
    # the box 5 cm in front is inside the blind zone: nothing in front of the sensor closer than 3 m
    ahead = (np.abs(np.arctan2(pts[:, 1], pts[:, 0])) < np.radians(20)) & (pts[:, 2] < 0.1)
    assert ahead.sum() == 0
    # rays that hit the robot's own guard plate (a geom of base_link, 0.28 m behind): dropped,
    # and the wall behind it is in its shadow
    _, _, lidar = make(imperfections=CLEAN)
    pts = one_frame(lidar)
    az = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    el = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    behind_guard = (np.abs(az) > 165) & (np.abs(el) < 15)
    assert behind_guard.sum() == 0
    assert ((np.abs(az) > 150) & (np.abs(el) < 15)).sum() > 100  # beside it the wall is seen


def test_motion_distortion_follows_the_robot_during_the_sweep():
    model, data, lidar = make(imperfections=CLEAN)
    v = 1.0
    qadr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "base_free")]
    frame = None
    for tick in range(1, 21):  # 100 Hz ticks for 0.2 s
        t = tick * 0.01
        frame = lidar.step(t) if frame is None else frame
        data.qpos[qadr] = v * t  # world moves the robot before the next tick
    assert frame is not None
    times = lidar.last_frame_times
    assert times.min() >= 0.0 and times.max() < 0.1
    wall = (frame[:, 0] > 2.0) & (np.abs(frame[:, 1]) < 1.5) & (frame[:, 2] < 3.0)  # not the ceiling
    x, tt = frame[wall, 0], times[wall]
    slope = np.polyfit(tt, x, 1)[0]
    assert slope == pytest.approx(-v, rel=0.15)  # wall approaches at the robot's speed
    assert x.max() - x.min() > 0.08  # a real spread, not one pose


def test_intensity_from_surface_colour():
    _, _, lidar = make(imperfections=CLEAN)
    pts = one_frame(lidar)
    walls = (np.abs(pts[:, 1]) < 2.9) & (pts[:, 2] < 3.0) & (pts[:, 2] > -0.35)  # not floor/ceiling
    front = pts[walls & (pts[:, 0] > 2.99)]
    back = pts[walls & (pts[:, 0] < -2.99)]
    assert np.allclose(front[:, 3], 0.9 * 150, atol=0.5) and np.allclose(back[:, 3], 0.1 * 150, atol=0.5)


def test_clean_signal_exactly_when_imperfections_off_and_determinism():
    model, data, lidar = make(imperfections=CLEAN)
    pts = one_frame(lidar)
    # reference: a bare mj_multiRay of the same nominal beams
    cfg = lidar.config
    dirs = ScanPattern(cfg).directions(0, cfg.points_per_frame)
    az, el = scan_angles(0, cfg.points_per_frame, cfg)
    assert np.allclose(dirs, np.c_[np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    pos, R = lidar.sensor_pose()
    gid = np.zeros(len(dirs), np.int32)
    dist = np.zeros(len(dirs))
    mujoco.mj_multiRay(
        model,
        data,
        pos,
        (dirs @ R.T).ravel(),
        None,
        1,
        lidar.exclude_body,
        gid,
        dist,
        None,
        len(dirs),
        cfg.max_range_m,
    )
    keep = (dist >= 0.1) & ~lidar._self_geom[gid]
    assert np.array_equal(pts[:, :3], (dirs[keep] * dist[keep, None]).astype(np.float32))
    # imperfections on: seeded, reproducible, seed-dependent; run-time scale 0 gives clean again
    a = one_frame(make(seed=5)[2])
    b = one_frame(make(seed=5)[2])
    c = one_frame(make(seed=6)[2])
    assert np.array_equal(a, b) and not np.array_equal(a[: len(c)], c[: len(a)])
    _, _, lidar = make(seed=5)
    for chain in (lidar.chain_dir, lidar.chain_range):
        for name in chain.names():
            chain[name].scale = 0.0
    assert np.array_equal(one_frame(lidar), pts)


def test_encode_points_is_pointcloud2_layout():
    _, _, lidar = make(imperfections=CLEAN)
    pts = one_frame(lidar)
    buf = encode_points(pts)
    assert len(buf) == 16 * len(pts)
    assert np.array_equal(np.frombuffer(buf, "<f4").reshape(-1, 4), pts)
    with pytest.raises(ValueError, match="N x 4"):
        encode_points(pts[:, :3])


def test_bad_config_names_the_field():
    model = mujoco.MjModel.from_xml_string(ROOM.format(extra=""))
    with pytest.raises(ValueError, match="no site named 'lidar'"):
        Mid360(model, mujoco.MjData(model), Mid360Config(site="lidar"))
    with pytest.raises(ValueError, match=r"mid360: unknown key"):
        Mid360Config.from_dict({"rate": 10})
    with pytest.raises(ValueError, match="min_range_m"):
        Mid360Config(min_range_m=50)


def test_a_sweep_cast_in_slices_equals_one_cast_when_the_robot_stands_still():
    """Noise on: directions, tilts and range noise are drawn per sweep, so how the world ticks
    slice the sweep (1, 10 or 37 slices) changes nothing while the pose is fixed; two sweeps
    check that the per-sweep state restarts cleanly."""

    def two_sweeps(slices: int) -> list[np.ndarray]:
        _, _, lidar = make(seed=3)
        out = []
        for sweep in range(2):
            for s in range(slices):
                lidar.scan_slice(0.1 * (sweep + s / slices), 0.1 * (sweep + (s + 1) / slices))
            out.append(lidar.frame())
        return out

    one, ten, many = two_sweeps(1), two_sweeps(10), two_sweeps(37)
    for a, b, c in zip(one, ten, many, strict=True):
        assert len(a) > 10_000 and np.array_equal(a, b) and np.array_equal(a, c)
    assert not np.array_equal(one[0][:1000], one[1][:1000])  # consecutive sweeps differ


def test_beam_pointing_error_is_isotropic_in_the_tangent_plane_with_the_configured_sigma():
    """The sensor's fast tilt (per-beam angle basis) and the generic projected 3-D noise agree."""
    from cosim.sim.sensors.corruptors import AngularNoise

    cfg = Mid360Config()
    n = cfg.points_per_frame
    pattern = ScanPattern(cfg)
    c, s, ce, se = pattern.trig(0, n)
    dirs = pattern.directions_from_trig(c, s, ce, se)
    e_az = np.c_[-s, c, np.zeros(n)]
    e_el = np.c_[-se * c, -se * s, ce]
    ang = AngularNoise(np.random.default_rng(3), sigma_deg=0.15)
    for tilt in (ang.tangent_from_trig(c, s, ce, se), ang.tangent(dirs)):
        t = tilt.astype(np.float64)
        assert np.abs(np.einsum("ij,ij->i", t, dirs)).max() < 1e-5  # no radial part
        a, b = np.einsum("ij,ij->i", t, e_az), np.einsum("ij,ij->i", t, e_el)
        assert abs(a.std() - 1) < 0.03 and abs(b.std() - 1) < 0.03 and abs(np.corrcoef(a, b)[0, 1]) < 0.03
    # what the sensor casts: tilted from the reported (nominal) beam by sigma per tangent axis
    _, _, lidar = make(seed=2)
    nominal, cast = lidar._beams(0, n)
    off = np.arccos(np.clip(np.einsum("ij,ij->i", nominal, cast) / np.linalg.norm(cast, axis=1), -1, 1))
    sigma = np.radians(lidar.config.imperfections.angular_sigma_deg)
    assert np.sqrt(np.mean(off**2) / 2) == pytest.approx(sigma, rel=0.03)
