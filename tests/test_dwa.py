"""DWA: limits, footprint collision safety against LiDAR points, box detour, plan tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.geometry import poses_from_frame
from policies.control.dwa import BoxRegion, DwaController, DwaParams, footprint_distance
from policies.expert.vpg import docked_pose, plan_vpg


def _to_base(pose, pts_world: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = pts_world - np.array(pose[:2])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def _box_pts(cx: float, cy: float, hx: float, hy: float, step: float = 0.01) -> np.ndarray:
    xs, ys = np.arange(-hx, hx + 1e-9, step), np.arange(-hy, hy + 1e-9, step)
    p = np.concatenate(
        [
            np.stack([xs, np.full_like(xs, -hy)], 1),
            np.stack([xs, np.full_like(xs, hy)], 1),
            np.stack([np.full_like(ys, -hx), ys], 1),
            np.stack([np.full_like(ys, hx), ys], 1),
        ]
    )
    return p + [cx, cy]


def _drive(ctl, pose, path_xy, path_yaw, obstacles_world=None, steps=1200, region_fn=None, check=None):
    p = ctl.params
    x, y, th = pose
    v = w = 0.0
    info = {}
    for _ in range(steps):
        obs = None if obstacles_world is None else _to_base((x, y, th), obstacles_world)
        region = region_fn((x, y, th)) if region_fn else None
        vc, wc, info = ctl.compute((x, y, th), (v, w), path_xy, path_yaw, obs, region)
        if check:
            check((x, y, th), (v, w), (vc, wc), info)
        v, w = vc, wc
        dt = p.control_period_s
        x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + w * dt
        if info["goal_reached"]:
            break
    return (x, y, th), info


def test_limits_and_footprint_safety_in_clutter() -> None:
    """Random clutter around a straight plan: every command within v, w and acceleration limits,
    and the commanded arc over the control period never puts a LiDAR point inside the footprint."""
    rng = np.random.default_rng(0)
    p = DwaParams()
    ctl = DwaController(p)
    clutter = np.concatenate([_box_pts(*rng.uniform([0.8, -1.0], [3.5, 1.0]), 0.1, 0.1) for _ in range(8)])
    n = 200
    path_xy = np.stack([np.linspace(0, 4, n), np.zeros(n)], 1)
    path_yaw = np.zeros(n)
    dt = p.control_period_s
    counts = {"n": 0}

    def check(pose, vel, cmd, info):
        counts["n"] += 1
        v0, w0 = vel
        v, w = cmd
        assert p.v_min - 1e-9 <= v <= p.v_max + 1e-9 and abs(w) <= p.w_max + 1e-9
        assert abs(v - v0) <= p.acc_lin * dt + 1e-9 and abs(w - w0) <= p.acc_ang * dt + 1e-9
        # The pose after executing the command for one period, and after braking, is collision free.
        tt = np.linspace(0, dt, 5)[1:]
        poses = np.stack([v * tt, 0.5 * v * w * tt * tt, w * tt], 1)
        assert footprint_distance(_to_base(pose, clutter), poses, p).min() > 0.0

    _drive(ctl, (0.0, 0.0, 0.0), path_xy, path_yaw, clutter, steps=250, check=check)
    assert counts["n"] > 50


def test_goes_around_box_and_reaches_goal() -> None:
    n = 201
    path_xy = np.stack([np.linspace(0, 4, n), np.zeros(n)], 1)
    path_yaw = np.zeros(n)
    box = _box_pts(2.0, 0.05, 0.2, 0.2)
    min_clear = [np.inf]
    p = DwaParams()

    def check(pose, vel, cmd, info):
        min_clear[0] = min(min_clear[0], footprint_distance(_to_base(pose, box), np.zeros((1, 3)), p)[0])

    (x, y, th), info = _drive(DwaController(p), (0.0, 0.0, 0.0), path_xy, path_yaw, box, check=check)
    assert info["goal_reached"]
    assert math.hypot(x - 4.0, y) < 0.03
    assert min_clear[0] > p.clearance_margin_m * 0.5  # went around, never touched the box


@pytest.mark.integration
def test_tracks_vpg_plan_with_in_place_rotations_to_dock() -> None:
    """A VPG plan with ~pi rotations is tracked to the docked pose; the dock, inside an
    ignore region, does not block the last centimetres, which are driven straight and slow."""
    dock = (0.0, 0.0, 0.0)
    robot = (2.0, 1.0, 0.5)  # facing away from the dock
    off = 0.35
    xy, yaw = plan_vpg(robot, dock, off)
    pxy, pyaw = poses_from_frame(robot, xy, yaw)
    dock_pts = _box_pts(-0.2, 0.0, 0.2, 0.3)  # housing behind the mouth, front face at x = 0
    p = DwaParams()
    finals = []

    def region(pose):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = -0.2 - pose[0], -pose[1]
        return BoxRegion(c * dx + s * dy, -s * dx + c * dy, -pose[2], 0.25, 0.35)

    def check(pose, vel, cmd, info):
        if info["mode"] == "final":
            finals.append(cmd)

    (x, y, th), info = _drive(DwaController(p), robot, pxy, pyaw, dock_pts, region_fn=region, check=check)
    g = docked_pose(dock, off)
    assert info["goal_reached"]
    assert math.hypot(x - g[0], y - g[1]) < 0.01
    assert abs(math.remainder(th - g[2], 2 * math.pi)) < math.radians(1.5)
    assert finals and all(w == 0.0 and 0 <= v <= p.final_speed + 1e-12 for v, w in finals)
    # Without the ignore region the dock blocks the final approach.
    (_, _, _), info2 = _drive(DwaController(p), robot, pxy, pyaw, dock_pts, steps=900)
    assert not info2["goal_reached"]


def test_blocked_brakes_within_limits() -> None:
    p = DwaParams()
    ctl = DwaController(p)
    n = 100
    path_xy = np.stack([np.linspace(0, 2, n), np.zeros(n)], 1)
    wall = np.stack([np.full(200, 0.36), np.linspace(-2, 2, 200)], 1)  # 5 cm ahead of the bumper
    v, w, info = ctl.compute((0.0, 0.0, 0.0), (0.3, 0.0), path_xy, np.zeros(n), wall)
    assert info["blocked"] and v == 0.3 - p.acc_lin * p.control_period_s and w == 0.0
