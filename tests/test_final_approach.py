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
