"""EKF: on a skid-steer turning run (wheel yaw rate off by slip) it beats wheel odometry on heading."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.control.ekf import EkfParams, PlanarEkf


def _turning_run(rng: np.random.Generator, slip: float, bias: float, duration: float = 40.0):
    """True (v, w) profile at 200 Hz: stand 2 s, then alternate straights and turns."""
    dt = 1.0 / 200.0
    t = np.arange(0.0, duration, dt)
    v = np.where(t < 2.0, 0.0, 0.3)
    w = np.zeros_like(t)
    phase = ((t - 2.0) // 4.0).astype(int)
    turning = (t >= 2.0) & (phase % 2 == 1)
    w[turning] = np.where(phase[turning] % 4 == 1, 0.8, 0.5)
    yaw = np.concatenate([[0.0], np.cumsum(w[:-1] * dt)])
    gyro = w + bias + rng.normal(0.0, 1.1e-3, len(t))  # ICM-40609-D white noise at 200 Hz
    wheel_w = w * slip + rng.normal(0.0, 0.005, len(t))  # skid steer: wheel rate overestimates
    wheel_v = v * (1.0 + 0.01) + rng.normal(0.0, 0.003, len(t))
    return t, dt, yaw, gyro, wheel_v, wheel_w


@pytest.mark.parametrize("slip", [1.1, 1.2])
def test_ekf_heading_beats_wheel_only(slip: float) -> None:
    rng = np.random.default_rng(11)
    bias = math.radians(0.3)
    t, dt, yaw_true, gyro, wheel_v, wheel_w = _turning_run(rng, slip, bias)
    ekf = PlanarEkf(EkfParams())
    wheel_yaw = 0.0
    err_ekf, err_wheel = [], []
    for k in range(len(t)):
        ekf.advance_to(float(t[k]))
        ekf.update_gyro(float(gyro[k]))
        if k % 4 == 0:  # wheel odometry at 50 Hz
            ekf.update_odom(float(wheel_v[k]), float(wheel_w[k]))
        wheel_yaw += wheel_w[k] * dt
        err_ekf.append(abs(math.remainder(ekf.pose[2] - yaw_true[k], 2 * math.pi)))
        err_wheel.append(abs(math.remainder(wheel_yaw - yaw_true[k], 2 * math.pi)))
    total_turn = float(np.sum(np.abs(np.diff(yaw_true))))
    e_ekf, e_wheel = err_ekf[-1], err_wheel[-1]
    # The stated margin: EKF final heading error < 10 % of wheel-only and below 1.5 degrees,
    # while wheel-only is off by most of (slip - 1) x total rotation.
    assert e_wheel > 0.5 * (slip - 1.0) * total_turn
    assert e_ekf < 0.1 * e_wheel, (e_ekf, e_wheel)
    assert e_ekf < math.radians(1.5)
    assert max(err_ekf) < math.radians(2.0)
    # The bias is learned during the standstill and the straights.
    assert abs(ekf.gyro_bias - bias) < math.radians(0.1)


def test_ekf_position_follows_unicycle() -> None:
    ekf = PlanarEkf()
    for k in range(1, 401):  # 2 s at 200 Hz: 0.2 m/s while turning at 0.5 rad/s, perfect sensors
        ekf.advance_to(k * 0.005)
        ekf.update_gyro(0.5)
        ekf.update_odom(0.2, 0.5)
    r = 0.2 / 0.5
    # exact arc end (the filter needs a few samples to pick up the speed from rest)
    x_exp, y_exp = r * math.sin(1.0), r * (1 - math.cos(1.0))
    x, y, yaw = ekf.pose
    assert abs(yaw - 1.0) < 0.02
    assert math.hypot(x - x_exp, y - y_exp) < 0.02


def test_ekf_rejects_bad_input_and_old_stamps() -> None:
    ekf = PlanarEkf()
    with pytest.raises(ValueError, match="predict"):
        ekf.predict(-0.1)
    with pytest.raises(ValueError, match="update_gyro"):
        ekf.update_gyro(float("nan"))
    assert ekf.advance_to(1.0)
    assert not ekf.advance_to(0.5)
