"""The learned plan's final approach straightened onto its predicted end heading."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.expert.vpg import plan_vpg
from policies.final_approach import straighten_final_approach


def _arc_to_end(xy: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    return np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])


def _bent_path(bend_deg: float = 10.0):
    """A 2 m straight path whose end heading says +bend_deg while its points run along x."""
    xy = np.stack([np.linspace(0.0, 2.0, 41), np.zeros(41)], axis=1)
    yaw = np.zeros(41)
    yaw[-1] = math.radians(bend_deg)
    return xy, yaw


def test_the_final_approach_lies_on_the_line_of_the_end_pose():
    xy, yaw = _bent_path(10.0)
    out_xy, out_yaw = straighten_final_approach(xy, yaw, straight_m=0.5, blend_m=0.3)
    to_end = _arc_to_end(xy)
    last = to_end <= 0.5 + 1e-9
    normal = np.array([-math.sin(yaw[-1]), math.cos(yaw[-1])])
    cross = (out_xy[last] - xy[-1]) @ normal  # distance from the line through the end pose
    assert np.abs(cross).max() < 1e-9
    assert np.allclose(out_yaw[last], yaw[-1])
    # the end pose and the start are the network's; beyond straight + blend nothing moves
    assert np.array_equal(out_xy[-1], xy[-1]) and out_yaw[-1] == yaw[-1]
    far = to_end >= 0.8
    assert np.array_equal(out_xy[far], xy[far]) and np.array_equal(out_yaw[far], yaw[far])
    # the blend is smooth: no step between neighbouring points larger than the path's spacing allows
    steps = np.linalg.norm(np.diff(out_xy, axis=0), axis=1)
    assert steps.max() < 0.06


@pytest.mark.parametrize(
    "robot, dock",
    [((0.0, 0.0, 0.0), (2.5, 0.4, math.pi - 0.3)), ((0.0, 0.0, 0.4), (3.0, -1.0, math.pi + 0.5))],
)
def test_an_expert_path_is_a_fixed_point(robot, dock):
    xy, yaw = plan_vpg(robot, dock, 0.35)
    out_xy, out_yaw = straighten_final_approach(xy, yaw)
    assert np.abs(out_xy - xy).max() < 1e-9
    assert np.abs(np.angle(np.exp(1j * (out_yaw - yaw)))).max() < 1e-9


def test_zero_length_is_the_identity_and_bad_shapes_are_refused():
    xy, yaw = _bent_path()
    same_xy, same_yaw = straighten_final_approach(xy, yaw, straight_m=0.0)
    assert np.array_equal(same_xy, xy) and np.array_equal(same_yaw, yaw)
    with pytest.raises(ValueError, match="need xy"):
        straighten_final_approach(xy, yaw[:-1])
    with pytest.raises(ValueError, match=">= 0"):
        straighten_final_approach(xy, yaw, straight_m=-1.0)


def _curving_in(end=(1.31, -0.44), end_heading_deg=-42.6, n=33):
    """A path from the robot (origin, heading 0) that curves onto an end pose at a steep angle,
    as the network predicts from beside the dock axis (a quadratic Bezier through a point 0.6 m
    in front of the end)."""
    e, h = np.array(end), math.radians(end_heading_deg)
    mid = e - 0.6 * np.array([math.cos(h), math.sin(h)])
    u = np.linspace(0.0, 1.0, n)[:, None]
    xy = 2 * u * (1 - u) * mid + u * u * e
    yaw = np.append(np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0])), h)
    yaw[0] = 0.0
    return xy, yaw


def test_a_path_curving_in_at_the_end_is_staged_straight_through_a_pose_on_the_dock_axis():
    from policies.control.dwa import DwaParams, split_segments
    from policies.final_approach import stage_off_axis_approach

    xy, yaw = _curving_in()
    out_xy, out_yaw, staged = stage_off_axis_approach(xy, yaw, staging_m=1.8, straight_m=1.3)
    assert staged
    # Same start and end pose; the last 1.8 m lie on the end pose's axis, with its heading.
    assert np.array_equal(out_xy[0], [0.0, 0.0]) and np.allclose(out_xy[-1], xy[-1])
    assert np.isclose(out_yaw[-1], yaw[-1])
    to_end = _arc_to_end(out_xy)
    last = to_end <= 1.8 + 1e-9
    normal = np.array([-math.sin(yaw[-1]), math.cos(yaw[-1])])
    assert np.abs((out_xy[last] - xy[-1]) @ normal).max() < 1e-9
    inside = to_end < 1.8 - 1e-6  # the staging pose itself comes twice: arriving, then turned
    assert np.allclose(np.angle(np.exp(1j * (out_yaw[inside] - yaw[-1]))), 0.0)
    assert math.isclose(
        to_end[0], 1.8 + np.linalg.norm(xy[-1] - 1.8 * np.array([np.cos(yaw[-1]), np.sin(yaw[-1])]))
    )
    # What the controller drives: turn in place, straight, turn in place, straight.
    kinds = [s.kind for s in split_segments(out_xy, out_yaw, DwaParams())]
    assert kinds == ["rotate", "translate", "rotate", "translate"]
    # A staged path is straight where it has to be: staging it again changes nothing.
    again = stage_off_axis_approach(out_xy, out_yaw, staging_m=1.8, straight_m=1.3)
    assert again[2] is False and again[0] is out_xy


@pytest.mark.parametrize("turn_deg, staged", [(20.0, False), (30.0, True)])
def test_staging_starts_where_the_last_metres_turn_more_than_the_limit(turn_deg: float, staged: bool):
    # 1.5 m straight, then an arc turning by turn_deg over 0.5 m, then 0.6 m straight: the whole
    # turn lies in the last 1.3 m. A small correction is driven as predicted (its slip is
    # millimetres); a larger one is staged. The same path turning before its last 1.3 m is not.
    from policies.final_approach import STRAIGHT_TURN_RAD, stage_off_axis_approach, turning_near_end

    assert bool(math.radians(turn_deg) > STRAIGHT_TURN_RAD) is staged
    heading = np.concatenate(
        [np.zeros(30), np.linspace(0.0, math.radians(turn_deg), 11)[1:], np.full(12, math.radians(turn_deg))]
    )
    step = 0.05
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(step * np.stack([np.cos(heading), np.sin(heading)], 1), 0)])
    yaw = np.concatenate([[0.0], heading])
    assert math.isclose(turning_near_end(xy, yaw, 1.3), math.radians(turn_deg), rel_tol=1e-9)
    assert stage_off_axis_approach(xy, yaw, staging_m=1.8, straight_m=1.3)[2] is staged
    assert stage_off_axis_approach(xy, yaw, staging_m=1.8, straight_m=0.5)[2] is False


def test_staging_off_and_bad_input():
    from policies.final_approach import stage_off_axis_approach

    xy, yaw = _curving_in()
    same = stage_off_axis_approach(xy, yaw, staging_m=0.0)
    assert same[2] is False and np.array_equal(same[0], xy) and np.array_equal(same[1], yaw)
    with pytest.raises(ValueError, match="need xy"):
        stage_off_axis_approach(xy, yaw[:-1])
    with pytest.raises(ValueError, match=">= 0"):
        stage_off_axis_approach(xy, yaw, staging_m=-1.0)
