"""Headings along the path: sideways first steps become turn-then-straight, positions untouched."""

from __future__ import annotations

import math

import numpy as np

from learning import metrics as M
from policies.path_headings import headings_along_path


def test_a_sideways_first_step_becomes_a_turn_then_a_straight():
    xy = np.array([[0.02, 0.10], [0.5, 0.10], [1.0, 0.10]])
    yaw = np.zeros(3)
    assert "sideways motion at step 0" in M.plausibility_violation(xy, yaw)
    new = headings_along_path(xy, yaw)
    assert math.isclose(new[0], math.atan2(0.10, 0.02)) and new[1] == 0.0 and new[2] == 0.0
    assert M.plausibility_violation(xy, new) is None


def test_positions_and_final_heading_are_kept_and_reversing_stays_reversing():
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(0.1, 0.02, (5, 32, 2)), axis=1)
    yaw = rng.normal(0, 0.3, (5, 32))
    new = headings_along_path(xy, yaw)
    assert new.shape == yaw.shape and np.array_equal(new[:, -1], yaw[:, -1])
    # a straight reverse: headings point ahead while the points go back; they stay pointing ahead
    back = np.stack([-0.1 * np.arange(1, 6), np.zeros(5)], -1)
    assert np.allclose(headings_along_path(back, np.zeros(5)), 0.0)
    assert np.allclose(headings_along_path(back, np.zeros(5), allow_reverse=False)[:-1], math.pi)


def test_what_the_repair_cannot_fix_is_a_turn_of_more_than_90_deg_between_steps():
    # a path that doubles back sharply: the repaired headings turn by 135 deg at point 2
    xy = np.array([[0.3, 0.0], [0.6, 0.0], [0.4, 0.2], [0.2, 0.4]])
    reason = M.plausibility_violation(xy, headings_along_path(xy, np.zeros(4), allow_reverse=False))
    assert reason is not None and reason.startswith("turn at step 2")
    # a path that only starts sideways, then drives on: repaired
    line = np.stack([0.05 * np.arange(1, 33), np.full(32, 0.08)], -1)
    assert M.plausibility_violation(line, np.zeros(32)).startswith("sideways motion at step 0")
    assert M.plausibility_violation(line, headings_along_path(line, np.zeros(32))) is None
