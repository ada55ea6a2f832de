"""Planar EKF (filterpy) fusing skid-steer wheel odometry with the MID-360's IMU gyro.

State ``[x, y, yaw, v, w, b]``: pose in ``odom``, body forward speed and yaw rate, and the
gyro's z bias. Process model: constant velocity on a unicycle; ``v``, ``w`` and ``b`` are
random walks. Measurements are linear (so filterpy's EKF update with a constant Jacobian is
exact); only the prediction is nonlinear, done in :meth:`PlanarEkf.predict`.

Why fuse this way (as ``robot_localization`` setups for skid-steer bases do): a skid-steer
base's wheel-derived yaw rate is wrong while turning, because the wheels slip sideways and
the effective track is wider than the geometric one, so wheel yaw integrates a scale error.
The gyro measures the true rate but drifts with its bias. The odometry yaw-rate noise is
therefore modelled as growing with the turn rate (``odom_w_std + odom_w_slip * |w|``); while
driving straight or standing, the odometry's ``w ~ 0`` is trustworthy and makes the gyro bias
observable.

Noise parameters and where they come from:

* gyro white noise: TDK ICM-40609-D (the MID-360's IMU) datasheet DS-000330 rev 1.2 gives a
  rate noise density of 4.5 mdps/sqrt(Hz); sampled at 200 Hz that is
  4.5e-3 * sqrt(200) = 0.064 deg/s = 1.1e-3 rad/s per sample. ``gyro_std`` defaults to 2e-3
  rad/s (a factor ~2 for vibration on a moving base).
* gyro bias: turn-on bias of consumer MEMS gyros is up to a few deg/s before calibration; a
  calibrated unit holds ~0.1-0.5 deg/s. Prior std ``bias0_std`` 0.5 deg/s; random walk
  ``bias_rw`` 1e-4 rad/s/sqrt(s) (bias drift over a docking run is tiny).
* wheel odometry: ``odom_v_std`` 0.01 m/s + 3 % of speed (encoder quantisation and wheel
  radius error); yaw rate ``odom_w_std`` 0.01 rad/s + ``odom_w_slip`` 0.4 x |w| (skid-steer
  slip: the wheel-derived rate of skid steers is off by tens of percent in turns).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from bridge.geometry import wrap_angle_exact

log = logging.getLogger(__name__)

IX, IY, IYAW, IV, IW, IB = range(6)


@dataclass(frozen=True)
class EkfParams:
    """Noise model (see the module docstring for the sources)."""

    gyro_std: float = 2e-3
    bias0_std: float = math.radians(0.5)
    bias_rw: float = 1e-4
    odom_v_std: float = 0.01
    odom_v_rel: float = 0.03
    odom_w_std: float = 0.01
    odom_w_slip: float = 0.4
    accel_std: float = 1.0  # m/s^2, random-walk drive of v (SCOUT accelerations are ~1 m/s^2)
    ang_accel_std: float = 2.0  # rad/s^2, random-walk drive of w
    max_dt: float = 0.5

    def __post_init__(self) -> None:
        for name in ("gyro_std", "bias0_std", "odom_v_std", "odom_w_std", "accel_std", "ang_accel_std"):
            if not getattr(self, name) > 0:
                raise ValueError(f"EkfParams.{name} must be > 0, got {getattr(self, name)!r}")


class PlanarEkf:
    """The filter; call :meth:`predict` with the time since the last call, then the updates.

    :meth:`advance_to` does the bookkeeping for stamped messages (drops out-of-order ones).
    """

    _H_ODOM = np.array([[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0]], dtype=np.float64)
    _H_GYRO = np.array([[0, 0, 0, 0, 1, 1]], dtype=np.float64)

    def __init__(self, params: EkfParams | None = None, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        self.params = params or EkfParams()
        self.kf = ExtendedKalmanFilter(dim_x=6, dim_z=2)
        self.t: float | None = None
        self.reset(pose)

    def reset(self, pose: tuple[float, float, float] = (0.0, 0.0, 0.0), t: float | None = None) -> None:
        """Start at ``pose`` with zero velocity; small pose uncertainty, the bias prior from params."""
        p = self.params
        self.kf.x = np.array([pose[0], pose[1], pose[2], 0.0, 0.0, 0.0], dtype=np.float64)
        self.kf.P = np.diag([1e-6, 1e-6, 1e-6, 0.01, 0.01, p.bias0_std**2])
        self.t = t

    # ------------------------------------------------------------------ prediction
    def predict(self, dt: float) -> None:
        """Propagate by ``dt`` seconds (unicycle, exact arc for constant v, w)."""
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"PlanarEkf.predict: dt must be finite and >= 0, got {dt!r}")
        if dt == 0:
            return
        p = self.params
        if dt > p.max_dt:
            log.warning("PlanarEkf.predict: dt %.3f s > max_dt %.3f s (inputs stale?)", dt, p.max_dt)
        x = self.kf.x
        yaw, v, w = x[IYAW], x[IV], x[IW]
        c, s = math.cos(yaw + 0.5 * w * dt), math.sin(yaw + 0.5 * w * dt)
        F = np.eye(6)
        F[IX, IYAW] = -v * s * dt
        F[IX, IV] = c * dt
        F[IX, IW] = -0.5 * v * s * dt * dt
        F[IY, IYAW] = v * c * dt
        F[IY, IV] = s * dt
        F[IY, IW] = 0.5 * v * c * dt * dt
        F[IYAW, IW] = dt
        x_new = x.copy()
        x_new[IX] += v * c * dt
        x_new[IY] += v * s * dt
        x_new[IYAW] = wrap_angle_exact(yaw + w * dt)
        Q = np.zeros((6, 6))
        Q[IV, IV] = (p.accel_std**2) * dt
        Q[IW, IW] = (p.ang_accel_std**2) * dt
        Q[IB, IB] = (p.bias_rw**2) * dt
        self.kf.x = x_new
        self.kf.F = F
        self.kf.P = F @ self.kf.P @ F.T + Q
        self.kf.x_prior = self.kf.x.copy()
        self.kf.P_prior = self.kf.P.copy()

    def advance_to(self, t: float) -> bool:
        """Predict up to time ``t``; returns False (and does nothing) for a stamp older than the state."""
        if self.t is None:
            self.t = t
            return True
        if t < self.t:
            return False
        self.predict(t - self.t)
        self.t = t
        return True

    # ------------------------------------------------------------------ updates
    def update_odom(self, v: float, w: float, v_std: float | None = None, w_std: float | None = None) -> None:
        """Fuse a wheel-odometry twist (body v, yaw rate); std defaults from the slip model."""
        p = self.params
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"PlanarEkf.update_odom: non-finite twist v={v!r}, w={w!r}")
        sv = v_std if v_std is not None else p.odom_v_std + p.odom_v_rel * abs(v)
        sw = w_std if w_std is not None else p.odom_w_std + p.odom_w_slip * abs(w)
        H = self._H_ODOM
        self.kf.update(
            np.array([v, w]), HJacobian=lambda _x: H, Hx=lambda x: H @ x, R=np.diag([sv * sv, sw * sw])
        )

    def update_gyro(self, wz: float, std: float | None = None) -> None:
        """Fuse one gyro z sample (rad/s, body frame: the MID-360 is mounted level)."""
        if not math.isfinite(wz):
            raise ValueError(f"PlanarEkf.update_gyro: non-finite rate {wz!r}")
        sg = std if std is not None else self.params.gyro_std
        H = self._H_GYRO
        self.kf.update(np.array([wz]), HJacobian=lambda _x: H, Hx=lambda x: H @ x, R=np.array([[sg * sg]]))

    # ------------------------------------------------------------------ accessors
    @property
    def pose(self) -> tuple[float, float, float]:
        x = self.kf.x
        return float(x[IX]), float(x[IY]), float(x[IYAW])

    @property
    def velocity(self) -> tuple[float, float]:
        return float(self.kf.x[IV]), float(self.kf.x[IW])

    @property
    def gyro_bias(self) -> float:
        return float(self.kf.x[IB])

    @property
    def covariance(self) -> np.ndarray:
        return self.kf.P.copy()
