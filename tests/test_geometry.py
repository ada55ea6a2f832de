"""bridge.geometry: wrap ranges and identities, SE(2) against plain 3 x 3 matrices.

The reference formulas below are the ones the callers computed inline before they shared this
module; the bit-for-bit comparisons hold every caller's numerics unchanged.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.geometry import (
    points_from_frame,
    points_to_frame,
    poses_from_frame,
    poses_to_frame,
    se2_compose,
    se2_inverse,
    se2_relative,
    wrap_angle,
    wrap_angle_atan2,
    wrap_angle_exact,
    wrap_angle_lo,
)

PI = math.pi
EDGES = [0.0, -0.0, PI, -PI, 2 * PI, -2 * PI, 3 * PI, -3 * PI, 1e-300, -1e-300, 1e-17, -1e-17]
EDGES += [math.nextafter(PI, 0.0), math.nextafter(PI, 4.0)]
EDGES += [math.nextafter(-PI, 0.0), math.nextafter(-PI, -4.0)]


def _angles(n: int = 20000) -> np.ndarray:
    rng = np.random.default_rng(7)
    wide, inside = rng.uniform(-20.0, 20.0, n), rng.uniform(-PI, PI, n)
    return np.concatenate([EDGES, wide, inside, rng.normal(0, 1e-6, 200)])


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def _mat(p) -> np.ndarray:
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])


def _pose(m: np.ndarray) -> tuple[float, float, float]:
    return (m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0]))


def _same_angle(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2 * PI)) < 1e-9


# ---- wrap: ranges and identities ------------------------------------------------------------


def test_wrap_angle_range_and_boundary():
    w = wrap_angle(_angles())
    assert np.all(w > -PI) and np.all(w <= PI)
    assert wrap_angle(PI) == PI and wrap_angle(-PI) == PI and wrap_angle(3 * PI) == PI
    assert isinstance(wrap_angle(1.0), float) and isinstance(wrap_angle(np.array([1.0])), np.ndarray)


def test_wrap_angle_lo_range_and_boundary():
    a = _angles()
    w = wrap_angle_lo(a)
    assert np.all(w >= -PI) and np.all(w <= PI)
    assert wrap_angle_lo(PI) == -PI and wrap_angle_lo(-PI) == -PI
    # +pi only where a + pi rounds to just below a multiple of 2 pi (a hair under -pi, say).
    top = a[w == PI]
    assert np.all(np.abs(np.remainder(top + PI, 2 * PI) - 2 * PI) < 1e-15)
    assert wrap_angle_lo(math.nextafter(-PI, -4.0)) == PI


def test_wrap_angle_exact_keeps_in_range_angles_and_is_periodic():
    a = _angles()
    inside = a[np.abs(a) < PI]
    assert np.array_equal(_bits([wrap_angle_exact(float(v)) for v in inside]), _bits(inside))
    w = np.array([wrap_angle_exact(float(v)) for v in a])
    assert np.all(np.abs(w) <= PI)
    for v in a[:2000]:
        assert _same_angle(wrap_angle_exact(float(v)), float(v))


def test_all_variants_agree_away_from_the_boundary():
    a = _angles()
    a = a[np.abs(np.abs(np.remainder(a, 2 * PI) - PI)) > 1e-6]  # not near an odd multiple of pi
    ref = np.array([wrap_angle_exact(float(v)) for v in a])
    for f in (wrap_angle, wrap_angle_lo, np.vectorize(wrap_angle_atan2)):
        assert np.allclose(f(a), ref, rtol=0, atol=1e-12)


# ---- wrap: bit-for-bit with the formulas it replaced ----------------------------------------


def test_wrap_angle_bits_match_the_replaced_formulas():
    a = _angles()
    w = np.remainder(a + np.pi, 2 * np.pi) - np.pi  # learning.metrics / learning.data
    assert np.array_equal(_bits(wrap_angle(a)), _bits(np.where(w == -np.pi, np.pi, w)))
    w = np.mod(a + math.pi, 2.0 * math.pi) - math.pi  # policies.expert.vpg
    assert np.array_equal(_bits(wrap_angle(a)), _bits(np.where(w <= -math.pi, w + 2.0 * math.pi, w)))
    for v in a[:3000]:
        assert _bits(wrap_angle(float(v))) == _bits(wrap_angle(np.array([v]))[0])


def test_wrap_angle_lo_bits_match_the_dwa_formula():
    a = _angles()
    assert np.array_equal(_bits(wrap_angle_lo(a)), _bits((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi))
    f32 = a.astype(np.float32)  # dtype kept, as the inline formula kept it
    assert wrap_angle_lo(f32).dtype == np.float32
    assert np.array_equal(wrap_angle_lo(f32), (f32 + math.pi) % (2 * math.pi) - math.pi)


def test_scalar_wraps_match_their_formulas():
    for v in _angles()[:5000]:
        v = float(v)
        assert _bits(wrap_angle_exact(v)) == _bits(math.remainder(v, 2 * math.pi))
        assert _bits(wrap_angle_exact(v)) == _bits(math.remainder(v, math.tau))
        assert _bits(wrap_angle_atan2(v)) == _bits(math.atan2(math.sin(v), math.cos(v)))


# ---- SE(2) ----------------------------------------------------------------------------------


def _poses(n: int = 300) -> np.ndarray:
    rng = np.random.default_rng(11)
    return np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-3 * PI, 3 * PI, n)])


def test_compose_inverse_relative_against_matrices():
    P = _poses()
    for a, b in zip(P[:-1], P[1:], strict=True):
        ab = se2_compose(a, b)
        ref = _pose(_mat(a) @ _mat(b))
        assert np.allclose(ab[:2], ref[:2], atol=1e-9) and _same_angle(ab[2], ref[2])
        inv = se2_inverse(a)
        ref = _pose(np.linalg.inv(_mat(a)))
        assert np.allclose(inv[:2], ref[:2], atol=1e-9) and _same_angle(inv[2], ref[2])
        rel = se2_relative(a, b)  # frame first: a^-1 @ b
        ref = _pose(np.linalg.inv(_mat(a)) @ _mat(b))
        assert np.allclose(rel[:2], ref[:2], atol=1e-9) and _same_angle(rel[2], ref[2])
        back = se2_compose(a, rel)
        assert np.allclose(back[:2], b[:2], atol=1e-9) and _same_angle(back[2], b[2])
        assert abs(rel[2]) <= PI and abs(ab[2]) <= PI


def test_relative_argument_order():
    frame, pose = (1.0, 2.0, PI / 2), (1.0, 3.0, PI / 2)  # one metre ahead of the frame
    x, y, yaw = se2_relative(frame, pose)
    assert math.isclose(x, 1.0) and abs(y) < 1e-12 and yaw == 0.0


def test_se2_bits_match_the_replaced_formulas():
    P = [tuple(float(v) for v in p) for p in _poses()]
    for ref, pose in zip(P[:-1], P[1:], strict=True):
        dx, dy = pose[0] - ref[0], pose[1] - ref[1]
        c, s = math.cos(ref[2]), math.sin(ref[2])
        exact = (c * dx + s * dy, -s * dx + c * dy, math.remainder(pose[2] - ref[2], 2 * math.pi))
        trig_yaw = math.atan2(math.sin(pose[2] - ref[2]), math.cos(pose[2] - ref[2]))
        assert se2_relative(ref, pose) == exact
        assert se2_relative(ref, pose, wrap=wrap_angle_atan2) == (*exact[:2], trig_yaw)
        a, b = ref, pose
        c, s = math.cos(a[2]), math.sin(a[2])
        xy = (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1])
        assert se2_compose(a, b) == (*xy, math.remainder(a[2] + b[2], 2 * math.pi))
        trig_yaw = math.atan2(math.sin(a[2] + b[2]), math.cos(a[2] + b[2]))
        assert se2_compose(a, b, wrap=wrap_angle_atan2) == (*xy, trig_yaw)
        assert se2_inverse(a) == (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


@pytest.mark.parametrize("frame", [(0.0, 0.0, 0.0), (1.5, -2.0, 0.7), (-3.0, 4.0, -2.9)])
def test_array_transforms_round_trip_and_match_matrices(frame):
    rng = np.random.default_rng(3)
    xy, yaw = rng.uniform(-4, 4, (50, 2)), rng.uniform(-PI, PI, 50)
    lxy, lyaw = poses_to_frame(frame, xy, yaw)
    M = np.linalg.inv(_mat(frame))
    ref = (M @ np.column_stack([xy, np.ones(len(xy))]).T).T[:, :2]
    assert np.allclose(lxy, ref, atol=1e-12)
    assert np.allclose(lxy, points_to_frame(frame, xy), rtol=0, atol=0)
    bxy, byaw = poses_from_frame(frame, lxy, lyaw)
    assert np.allclose(bxy, xy, atol=1e-12) and np.allclose(wrap_angle(byaw - yaw), 0.0, atol=1e-12)
    assert np.array_equal(bxy, points_from_frame(frame, lxy))
    for k in range(0, 50, 7):
        one = se2_relative(frame, (xy[k, 0], xy[k, 1], yaw[k]))
        assert np.allclose(one[:2], lxy[k], atol=1e-12) and _same_angle(one[2], lyaw[k])
