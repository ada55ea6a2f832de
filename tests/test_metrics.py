"""Paper metrics against hand-computed examples, including the collision and plausibility rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from learning import metrics as M

RES = 0.05


def grid_with(cells_xy: list[tuple[float, float]], origin=(-2.0, -2.0), size=(80, 80)) -> np.ndarray:
    """Occupancy grid (rows = y) with the cells containing the given start-frame points set."""
    g = np.zeros(size, dtype=np.uint8)
    for x, y in cells_xy:
        g[int(math.floor((y - origin[1]) / RES + 1e-9)), int(math.floor((x - origin[0]) / RES + 1e-9))] = 1
    return g


def test_errors_hand_computed():
    gt_xy = np.array([[1.0, 0.0], [2.0, 0.0]])
    gt_yaw = np.radians([0.0, 179.0])
    pred_xy = np.array([[1.0, 0.3], [2.0, 0.04]])
    pred_yaw = np.radians([10.0, -178.0])  # 3 deg from 179 across the +-180 seam
    r = M.sample_metrics(pred_xy, pred_yaw, gt_xy, gt_yaw)
    assert r["l2_m"] == pytest.approx(0.17)
    assert r["aer_deg"] == pytest.approx(6.5)
    assert r["fdpe_m"] == pytest.approx(0.04)
    assert r["fdoe_deg"] == pytest.approx(3.0)
    assert r["final_ok"]


@pytest.mark.parametrize(
    "dx, dyaw_deg, ok",
    [(0.049, 4.9, True), (0.051, 0.0, False), (0.0, 5.1, False), (0.0, -5.1, False)],
)
def test_final_thresholds(dx, dyaw_deg, ok):
    gt_xy = np.array([[0.5, 0.0], [1.0, 0.0]])
    gt_yaw = np.zeros(2)
    pred_xy = gt_xy + [[0.0, 0.0], [dx, 0.0]]
    pred_yaw = np.radians([0.0, dyaw_deg])
    assert M.sample_metrics(pred_xy, pred_yaw, gt_xy, gt_yaw)["final_ok"] is ok


def test_collision_footprint_edges():
    path_xy = np.array([[0.5, 0.0], [1.0, 0.0]])
    yaw = np.zeros(2)
    org = (-2.0, -2.0)
    # half width 0.29 - margin 0.01 = 0.28; a cell centred at y=0.325 is clear, y=0.225 is hit
    clear = grid_with([(1.0, 0.33)], org)
    hit = grid_with([(1.0, 0.23)], org)
    assert M.first_collision(path_xy, yaw, clear, RES, org) is None
    at = M.first_collision(path_xy, yaw, hit, RES, org)
    assert at == pytest.approx((1.025, 0.225))
    # behind the start pose (prepended origin) the footprint reaches x = -0.306
    behind = grid_with([(-0.27, 0.0)], org)
    assert M.first_collision(path_xy, yaw, behind, RES, org) is not None
    assert M.first_collision(path_xy, yaw, behind, RES, org, start=None) is None


def test_collision_rotation_is_swept():
    """A cell straight ahead at 0.36 m is outside the footprint at yaw 0 and at yaw 90 deg, but
    the rectangle's corner passes over it during the in-place rotation (at 45 deg it sits at
    (0.255, -0.255) in the robot frame, inside 0.296 x 0.28)."""
    org = (-2.0, -2.0)
    g = np.zeros((80, 80), dtype=np.uint8)
    g[int((0.0 - org[1]) / RES), int((0.36 - org[0]) / RES) - 0] = 1  # cell [0.35, 0.40] x [0, 0.05]
    rows, cols = np.nonzero(g)
    cx, cy = org[0] + (cols[0] + 0.5) * RES, org[1] + (rows[0] + 0.5) * RES
    assert math.hypot(cx, cy) > 0.306 and cy < 0.28 and cx > 0.296
    for yaw in (0.0, math.pi / 2):
        assert M.first_collision([[0.0, 0.0]], [yaw], g, RES, org, start=None) is None
    assert M.first_collision([[0.0, 0.0]], [math.pi / 2], g, RES, org) is not None  # start yaw 0 prepended


def test_docking_contact_tolerance():
    """Touching the dock face is not a collision; pushing 6 cm into it is."""
    org = (-2.0, -2.0)
    g = np.zeros((80, 80), dtype=np.uint8)
    g[:, int((1.0 - org[0]) / RES) :] = 1  # dock housing: x >= 1.0
    touch = 1.0 - M.FOOTPRINT_LENGTH_M / 2
    path = np.array([[touch / 2, 0.0], [touch, 0.0]])
    assert M.path_collision_free(path, np.zeros(2), g, RES, org)
    assert not M.path_collision_free(path + [0.06, 0.0], np.zeros(2), g, RES, org)


def test_plausibility_rules():
    z2 = np.zeros(2)
    ok = M.plausibility_violation
    assert ok(np.array([[0.1, 0.0], [0.2, 0.0]]), z2) is None  # forward
    assert "sideways" in ok(np.array([[0.0, 0.1], [0.0, 0.2]]), z2)  # crab walk
    back = np.array([[-0.1, 0.0], [-0.2, 0.0]])
    assert ok(back, z2) is None
    assert "sideways" in ok(back, z2, M.Plausibility(allow_reverse=False))
    # rotate in place 80 deg, then drive along the new heading
    yaw = math.radians(80)
    assert ok(np.array([[0.0, 0.0], [0.1 * math.cos(yaw), 0.1 * math.sin(yaw)]]), [yaw, yaw]) is None
    # one step that drives 0.1 m along x and then turns 80 deg: the chord (0 deg) lies in [0, 80]
    assert ok(np.array([[0.1, 0.0]]), [yaw]) is None
    # ... but a chord at -20 deg with headings 0 -> 80 deg is 20 deg outside (> 15 deg slip)
    c = math.radians(-20)
    assert "sideways" in ok(np.array([[0.1 * math.cos(c), 0.1 * math.sin(c)]]), [yaw])
    c = math.radians(-10)
    assert ok(np.array([[0.1 * math.cos(c), 0.1 * math.sin(c)]]), [yaw]) is None
    assert "jump" in ok(np.array([[0.6, 0.0]]), [0.0])
    assert "turn" in ok(np.array([[0.0, 0.0]]), [math.radians(100)])
    # tiny translations are not judged (tracking noise), whatever their direction
    assert ok(np.array([[0.0, 0.015]]), [0.0]) is None
    assert "NaN" in ok(np.array([[np.nan, 0.0]]), [0.0])


def test_success_needs_every_rule_and_aggregate():
    gt_xy = np.array([[0.2, 0.0], [0.4, 0.0]])
    gt_yaw = np.zeros(2)
    org = (-2.0, -2.0)
    free = np.zeros((80, 80), dtype=np.uint8)
    wall = grid_with([(0.4, 0.2)], org)
    good = M.sample_metrics(gt_xy, gt_yaw, gt_xy, gt_yaw, free, RES, org)
    crash = M.sample_metrics(gt_xy, gt_yaw, gt_xy, gt_yaw, wall, RES, org)
    crab = M.sample_metrics(np.array([[0.0, 0.2], [0.4, 0.0]]), gt_yaw, gt_xy, gt_yaw, free, RES, org)
    assert good["success"] and good["l2_m"] == 0.0
    assert crash["final_ok"] and not crash["collision_free"] and not crash["success"]
    assert crab["final_ok"] and not crab["plausible"] and not crab["success"]
    agg = M.aggregate([good, crash, crab, good])
    assert agg["sr_pct"] == pytest.approx(50.0)
    assert agg["collision_free_pct"] == pytest.approx(75.0)
    assert agg["plausible_pct"] == pytest.approx(75.0)
    assert agg["l2_m"] == pytest.approx(math.hypot(0.2, 0.2) / 2 / 4)  # only crab errs, at its first point


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="pred_xy"):
        M.sample_metrics(np.zeros((3, 2)), np.zeros(3), np.zeros((4, 2)), np.zeros(4))
    with pytest.raises(ValueError, match="obstacle_map"):
        M.first_collision(np.zeros((2, 2)), np.zeros(2), np.zeros(5), RES, (0, 0))


def test_wilson_interval_known_answers():
    # 50 of 100: the textbook 40.38-59.62 %; none of 10 still leaves 27.8 % possible
    lo, hi = M.wilson_interval(50, 100)
    assert abs(lo - 40.383) < 1e-3 and abs(hi - 59.617) < 1e-3
    lo, hi = M.wilson_interval(0, 10)
    assert lo == 0.0 and abs(hi - 27.753) < 1e-3
    with pytest.raises(ValueError, match="n must be > 0"):
        M.wilson_interval(0, 0)


def test_sr_breakdown_groups_and_counts_the_failing_conditions():
    ok = dict(fdpe_m=0.01, fdoe_deg=1.0, collision_free=True, plausible=True, success=True)
    rows = [
        ok,
        {**ok, "fdpe_m": 0.2, "success": False},
        {**ok, "fdpe_m": 0.2, "plausible": False, "success": False},
        {**ok, "collision_free": False, "success": False},
    ]
    metas = [
        {"scene": "yard", "start": {"distance_m": 1.6}},
        {"scene": "yard", "start": {"distance_m": 3.9}},
        {"scene": "study", "start": {"distance_m": 2.5}},
        {"scene": "study", "start": {"distance_m": 4.0}},
    ]
    b = M.sr_breakdown(rows, metas)
    assert b["by_distance"] == {"1.5-2.5 m": {"n": 1, "sr_pct": 100.0}, "2.5-4 m": {"n": 3, "sr_pct": 0.0}}
    assert b["by_scene"] == {"study": {"n": 2, "sr_pct": 0.0}, "yard": {"n": 2, "sr_pct": 50.0}}
    assert b["failing"]["final_position"] == {"any": 2, "only": 1}
    assert b["failing"]["plausibility"] == {"any": 1, "only": 0}
    assert b["failing"]["collision"] == {"any": 1, "only": 1}
    assert b["failing"]["final_heading"] == {"any": 0, "only": 0}
