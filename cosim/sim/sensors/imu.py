"""IMU error model for the MID-360's built-in ICM-40609-D (published on ``scout/livox/imu``).

The continuous-time model is the standard one (Kalibr "IMU Noise Model"; Woodman, "An
introduction to inertial navigation", UCAM-CL-TR-696): measurement = true + bias + white
noise, bias = initial bias + random walk. Discretised at sample period ``dt``:

- white noise sigma = noise_density / sqrt(dt)
- bias increment sigma = random_walk * sqrt(dt)

Parameters and sources:

- gyro noise density 4.5 mdps/sqrt(Hz) and accel noise density 100 ug/sqrt(Hz): TDK
  InvenSense ICM-40609-D datasheet DS-000330 rev 1.2, "Features" (the MID-360 user manual
  names the ICM40609 as its IMU).
- bias random walks are not in the datasheet. Assumed: gyro 2e-5 rad/s^2/sqrt(Hz), accel
  2e-4 m/s^3/sqrt(Hz), typical Allan-variance results for consumer MEMS IMUs of this class
  (order of the values in Kalibr's examples and VINS/FAST-LIO configs); change them in the
  scenario when a real Allan-variance calibration of the unit exists.
- rate 200 Hz: livox_ros_driver2 publishes the MID-360 IMU at 200 Hz.

Gravity: MuJoCo's ``accelerometer`` sensor reports specific force, so at rest it reads
+9.81 m/s^2 along the site's axis that points up (z for a level ``imu`` site), as a real
accelerometer does. Note: livox_ros_driver2 publishes ``linear_acceleration`` in units of g
(a known quirk); ``accel_in_g=True`` reproduces that, the default keeps SI m/s^2.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from cosim.sim.sensors.d455 import _from_dict

log = logging.getLogger(__name__)

__all__ = ["ImuConfig", "ImuModel", "read_ideal_imu", "G"]

G = 9.80665  # standard gravity, m/s^2 (for the g-unit option)


@dataclass
class ImuConfig:
    rate_hz: float = 200.0
    enabled: bool = True  # False: ideal samples pass through exactly
    gyro_noise_density: float = math.radians(4.5e-3)  # rad/s/sqrt(Hz)
    accel_noise_density: float = 100e-6 * G  # m/s^2/sqrt(Hz)
    gyro_random_walk: float = 2e-5  # rad/s^2/sqrt(Hz)
    accel_random_walk: float = 2e-4  # m/s^3/sqrt(Hz)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s, initial (fault injectors add here)
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s^2, initial
    accel_in_g: bool = False
    gyro_sensor: str = "imu_gyro"
    accel_sensor: str = "imu_accel"

    def __post_init__(self):
        if not 0 < self.rate_hz <= 2000:
            raise ValueError(f"ImuConfig.rate_hz: must be in (0, 2000], got {self.rate_hz}")
        for name in ("gyro_noise_density", "accel_noise_density", "gyro_random_walk", "accel_random_walk"):
            if getattr(self, name) < 0:
                raise ValueError(f"ImuConfig.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("gyro_bias", "accel_bias"):
            if len(getattr(self, name)) != 3:
                raise ValueError(
                    f"ImuConfig.{name}: 3 values (x, y, z) expected, got {getattr(self, name)!r}"
                )

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "imu") -> ImuConfig:
        return _from_dict(cls, d, where)


class ImuModel:
    """Turns ideal gyro/accel samples into noisy ones; owns its bias state.

    ``gyro_bias`` / ``accel_bias`` are the current biases (initial + random walk so far); a
    fault injector may add to them at run time. ``noise_scale`` scales white noise and random
    walk together (0: only the biases remain).
    """

    def __init__(self, config: ImuConfig | None = None, rng: np.random.Generator | int | None = None):
        self.config = cfg = config or ImuConfig()
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.gyro_bias = np.asarray(cfg.gyro_bias, dtype=np.float64).copy()
        self.accel_bias = np.asarray(cfg.accel_bias, dtype=np.float64).copy()
        self.noise_scale = 1.0

    def sample(
        self, gyro: np.ndarray, accel: np.ndarray, dt: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Noisy (gyro rad/s, accel m/s^2 or g) from ideal ones, advancing the biases by ``dt``."""
        cfg = self.config
        gyro = np.asarray(gyro, dtype=np.float64)
        accel = np.asarray(accel, dtype=np.float64)
        if gyro.shape != (3,) or accel.shape != (3,):
            raise ValueError(
                f"ImuModel.sample: gyro and accel must be 3-vectors, got {gyro.shape}, {accel.shape}"
            )
        dt = 1.0 / cfg.rate_hz if dt is None else float(dt)
        if dt <= 0:
            raise ValueError(f"ImuModel.sample: dt must be > 0, got {dt}")
        if not cfg.enabled:
            g, a = gyro.copy(), accel.copy()
        else:
            s = self.noise_scale
            n = self.rng.standard_normal(12)
            self.gyro_bias += s * cfg.gyro_random_walk * math.sqrt(dt) * n[0:3]
            self.accel_bias += s * cfg.accel_random_walk * math.sqrt(dt) * n[3:6]
            g = gyro + self.gyro_bias + s * cfg.gyro_noise_density / math.sqrt(dt) * n[6:9]
            a = accel + self.accel_bias + s * cfg.accel_noise_density / math.sqrt(dt) * n[9:12]
        if cfg.accel_in_g:
            a = a / G
        return g, a


def read_ideal_imu(
    model: mujoco.MjModel, data: mujoco.MjData, config: ImuConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Ideal (gyro, accel) from the model's ``imu_gyro`` / ``imu_accel`` sensors (site frame).

    ``data`` must be after ``mj_forward``/``mj_step`` (sensordata is filled by the physics).
    """
    cfg = config or ImuConfig()
    out = []
    for name in (cfg.gyro_sensor, cfg.accel_sensor):
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
        if sid < 0:
            raise ValueError(f"read_ideal_imu: model has no sensor named {name!r}")
        adr, dim = model.sensor_adr[sid], model.sensor_dim[sid]
        out.append(np.array(data.sensordata[adr : adr + dim], dtype=np.float64))
    return out[0], out[1]
