"""VPG geometry: exact docked end pose, rotations kept in place, headings continuous elsewhere."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.geometry import poses_from_frame, poses_to_frame
from policies.expert.vpg import (
    VpgParams,
    docked_pose,
    plan_vpg,
    resample_path,
    vpg_waypoints,
)
from policies.registry import get_policy_config, list_policies

OFF = 0.35


def _starts(rng: np.random.Generator, n: int, dock=(1.0, -2.0, 0.7)):
    """Start poses all around the dock (any bearing, any heading), 0.3-4 m from the mouth."""
    for _ in range(n):
        d, b, h = rng.uniform(0.3, 4.0), rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)
        x, y = dock[0] + d * math.cos(dock[2] + b), dock[1] + d * math.sin(dock[2] + b)
        yield (x, y, math.atan2(dock[1] - y, dock[0] - x) + h), dock


def test_plan_ends_exactly_at_docked_pose_from_all_around() -> None:
    rng = np.random.default_rng(0)
    for robot, dock in _starts(rng, 200):
        xy, yaw = plan_vpg(robot, dock, OFF)
        wxy, wyaw = poses_from_frame(robot, xy, yaw)
        g = docked_pose(dock, OFF)
        assert np.allclose(wxy[-1], g[:2], atol=1e-9)
        assert abs(math.remainder(wyaw[-1] - g[2], 2 * math.pi)) < 1e-9
        assert np.allclose(xy[0], 0.0) and yaw[0] == pytest.approx(0.0)
        # The final straight lies on the dock axis, heading into the dock.
        assert math.hypot(*(wxy[-1] - wxy[-2])) < 0.021


def test_rotations_in_place_and_headings_continuous_elsewhere() -> None:
    rng = np.random.default_rng(1)
    p = VpgParams(step_m=0.02, step_rad=0.1)
    for robot, dock in _starts(rng, 100):
        xy, yaw = plan_vpg(robot, dock, OFF, p)
        step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        dyaw = np.diff(np.unwrap(yaw))
        rot = step < 1e-9
        assert np.all(step <= p.step_m + 1e-9)
        assert np.all(np.abs(dyaw[rot]) <= p.step_rad + 1e-9)  # rotations: several poses, small steps
        assert np.all(np.abs(dyaw[~rot]) < 1e-9)  # translations: heading constant
        # Translation heading equals the direction of travel (the robot drives forward).
        mv = np.flatnonzero(~rot)
        d = np.diff(xy, axis=0)[mv]
        assert np.allclose(np.cos(np.arctan2(d[:, 1], d[:, 0]) - yaw[mv + 1]), 1.0, atol=1e-6)
        # At most the paper's four steps: two rotation runs, two translation runs.
        runs = 1 + int(np.count_nonzero(np.diff(rot.astype(int))))
        assert runs <= 4


def test_virtual_point_and_large_rotation_survives() -> None:
    dock = (0.0, 0.0, 0.0)
    robot = (2.0, 0.0, 0.0)  # on the dock axis, facing away: must turn ~pi in place
    xy, yaw = plan_vpg(robot, dock, OFF, VpgParams(standoff_m=0.6, step_rad=0.1))
    at_start = np.all(np.abs(xy) < 1e-9, axis=1)
    assert np.count_nonzero(at_start) >= 31  # pi / 0.1 rad -> 32 poses at one position
    wp = vpg_waypoints(dock, OFF, VpgParams(standoff_m=0.6))
    assert np.allclose(wp.virtual_xy, [0.95, 0.0]) and np.allclose(wp.real_xy, [0.35, 0.0])
    wxy, _ = poses_from_frame(robot, xy, yaw)
    assert np.min(np.linalg.norm(wxy - wp.virtual_xy, axis=1)) < 1e-9


def test_resample_keeps_rotations() -> None:
    xy, yaw = plan_vpg((2.0, 1.0, 2.5), (0.0, 0.0, 0.0), OFF)
    rxy, ryaw = resample_path(xy, yaw, 64)
    assert rxy.shape == (64, 2) and ryaw.shape == (64,)
    step = np.linalg.norm(np.diff(rxy, axis=0), axis=1)
    assert np.count_nonzero(step < 1e-9) >= 3  # some samples sit at one position, turning
    assert np.allclose(rxy[-1], xy[-1]) and ryaw[-1] == pytest.approx(yaw[-1])


def test_frames_roundtrip_and_bad_input() -> None:
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(10, 2))
    yaws = rng.uniform(-3, 3, 10)
    f = (0.3, -1.2, 2.0)
    a, b = poses_to_frame(f, *poses_from_frame(f, pts, yaws))
    assert np.allclose(a, pts) and np.allclose(np.cos(b - yaws), 1.0)
    with pytest.raises(ValueError, match="robot_pose_world"):
        plan_vpg((0.0, float("nan"), 0.0), (0, 0, 0), OFF)
    with pytest.raises(ValueError, match="contact_offset_m"):
        plan_vpg((1.0, 0.0, 0.0), (0, 0, 0), -1.0)


def test_registry() -> None:
    assert {"expert", "marker"} <= set(list_policies())
    cfg = get_policy_config("expert", standoff_m=0.5)
    assert cfg.standoff_m == 0.5 and cfg.vpg_params().standoff_m == 0.5
    with pytest.raises(ValueError, match="unknown field"):
        get_policy_config("marker", no_such_field=1)
    with pytest.raises(KeyError, match="unknown policy"):
        get_policy_config("nope")
