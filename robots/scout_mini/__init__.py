"""AgileX SCOUT Mini: physical parameters (with sources) and the MuJoCo model builder.

Parameters live in ``params.yaml`` beside this file; every entry has a ``value``, a ``source`` and a
``verified`` flag. They are found through ``Path(__file__)`` so that an installed wheel works too.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

PARAMS_PATH = Path(__file__).with_name("params.yaml")
HARDWARE_PATH = Path(__file__).with_name("hardware.yaml")
LAUNCH_PATH = Path(__file__).with_name("launch_robot.yaml")


@dataclass(frozen=True)
class ScoutMiniParams:
    """Flat view of ``params.yaml``: field name = ``<section>_<key>``."""

    body_length_m: float
    body_width_m: float
    body_height_m: float
    body_ground_clearance_m: float
    body_mass_kg: float
    wheels_wheelbase_m: float
    wheels_track_m: float
    wheels_radius_m: float
    wheels_width_m: float
    wheels_mass_kg: float
    wheels_friction: float
    wheels_solref_timeconst_s: float
    wheels_solref_dampratio: float
    wheels_static_deflection_m: float
    wheels_armature_kgm2: float
    motion_max_linear_speed_mps: float
    motion_max_angular_speed_radps: float
    motion_max_linear_accel_mps2: float
    motion_max_angular_accel_radps2: float
    motion_wheel_torque_limit_nm: float
    motion_wheel_velocity_gain_nms: float
    motion_gear_ratio: float
    motion_encoder_ticks_per_wheel_rev: float
    motion_watchdog_s: float
    skid_effective_track_factor: float
    skid_cmd_track_factor: float
    skid_odom_track_factor: float
    sensors_d455_x_m: float
    sensors_d455_y_m: float
    sensors_d455_z_m: float
    sensors_d455_pitch_rad: float
    sensors_d455_color_fovy_deg: float
    sensors_d455_baseline_m: float
    sensors_d455_depth_offset_y_m: float
    sensors_mid360_x_m: float
    sensors_mid360_y_m: float
    sensors_mid360_z_m: float
    sensors_imu_offset_x_m: float
    sensors_imu_offset_y_m: float
    sensors_imu_offset_z_m: float
    charging_contact_x_m: float
    charging_contact_y_m: float
    charging_contact_z_m: float
    charging_contact_half_size_m: float

    # ---- derived quantities (kept here so that every user derives them the same way) ----
    @property
    def max_wheel_speed_radps(self) -> float:
        """Wheel angular speed at the rated top speed."""
        return self.motion_max_linear_speed_mps / self.wheels_radius_m

    @property
    def wheel_positions(self) -> dict[str, tuple[float, float, float]]:
        """Wheel centres in base_link, keyed by joint name (fl, fr, rl, rr).

        The soft simulated tyre sinks by ``wheels_static_deflection_m`` and MuJoCo rolls it about the
        mid-penetration point, so the centre sits half a deflection low and the collision sphere is
        half a deflection larger: loaded rolling radius = ``wheels_radius_m``, base_link on the ground.
        """
        a = self.wheels_wheelbase_m / 2
        b = self.wheels_track_m / 2
        r = self.wheels_radius_m - self.wheels_static_deflection_m / 2
        return {
            "wheel_fl": (a, b, r),
            "wheel_fr": (a, -b, r),
            "wheel_rl": (-a, b, r),
            "wheel_rr": (-a, -b, r),
        }

    @property
    def contact_front_x_m(self) -> float:
        """x of the front faces of the robot's charging plates in base_link."""
        return self.charging_contact_x_m + 0.002

    @property
    def footprint_half_extents(self) -> tuple[float, float]:
        """Half length / half width of the robot's plan-view rectangle (plates included)."""
        return (max(self.body_length_m / 2, self.contact_front_x_m), self.body_width_m / 2)

    @property
    def footprint_radius_m(self) -> float:
        hx, hy = self.footprint_half_extents
        return math.hypot(hx, hy)

    def replace(self, **changes: Any) -> ScoutMiniParams:
        return dataclasses.replace(self, **changes)


def load_params_raw(path: Path | str = PARAMS_PATH) -> dict[str, dict[str, dict[str, Any]]]:
    """The YAML with sources, for reports that must cite where a number came from (a fresh copy)."""
    p = Path(path)
    st = p.stat()
    return copy.deepcopy(_parse_params(str(p.resolve()), st.st_mtime_ns, st.st_size))


@functools.lru_cache(maxsize=8)
def _parse_params(path: str, _mtime_ns: int, _size: int) -> dict[str, dict[str, dict[str, Any]]]:
    # Parsed once per file version: every node of an in-process episode loads the parameters,
    # and YAML parsing was 3 % of a dataset sample.
    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
    return data


def load_params(path: Path | str = PARAMS_PATH, **overrides: float) -> ScoutMiniParams:
    """Load ``params.yaml`` into :class:`ScoutMiniParams`; unknown or missing keys are errors."""
    raw = load_params_raw(path)
    flat: dict[str, float] = {}
    for section, entries in raw.items():
        if not isinstance(entries, dict):
            raise ValueError(f"{path}: section '{section}' must be a mapping")
        for key, entry in entries.items():
            if not isinstance(entry, dict) or "value" not in entry or "source" not in entry:
                raise ValueError(f"{path}: '{section}.{key}' needs 'value' and 'source'")
            flat[f"{section}_{key}"] = float(entry["value"])
    names = {f.name for f in fields(ScoutMiniParams)}
    unknown = sorted(set(flat) - names)
    missing = sorted(names - set(flat))
    if unknown or missing:
        raise ValueError(f"{path}: unknown keys {unknown}, missing keys {missing}")
    bad = sorted(set(overrides) - names)
    if bad:
        raise ValueError(f"load_params: unknown override(s) {bad}")
    flat.update({k: float(v) for k, v in overrides.items()})
    return ScoutMiniParams(**flat)


def camera_rotation(pitch: float = 0.0) -> list[list[float]]:
    """Rotation, 3 x 3, of a colour optical frame (x right, y down, z forward) in base_link.

    The camera looks along base_link +x; ``pitch`` > 0 tilts the view down. The MJCF camera mount
    (robots/scout_mini/model.py) and :func:`T_base_camera` are both built from this.
    """
    c, s = math.cos(pitch), math.sin(pitch)
    # Columns: optical x = -y_base; optical y = down, tilted back by the pitch; optical z = forward, down.
    return [
        [0.0, -s, c],
        [-1.0, 0.0, 0.0],
        [0.0, -c, -s],
    ]


def T_base_camera(params: ScoutMiniParams | None = None) -> list[list[float]]:
    """D455 colour optical frame (x right, y down, z forward) -> base_link, 4 x 4, from params.yaml.

    The one source of the camera extrinsic: the simulated camera is mounted from the same
    ``sensors.d455_*`` entries and the same :func:`camera_rotation` (robots/scout_mini/model.py),
    and the policy uses this matrix in simulation and on the robot. ``d455_pitch_rad`` > 0 tilts
    the view down.
    """
    p = params or load_params()
    R = camera_rotation(p.sensors_d455_pitch_rad)
    t = (p.sensors_d455_x_m, p.sensors_d455_y_m, p.sensors_d455_z_m)
    return [[*R[i], t[i]] for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]


def lidar_mount_xyz(params: ScoutMiniParams | None = None) -> list[float]:
    """MID-360 optical centre (livox_frame origin) in base_link, from params.yaml (the one source)."""
    p = params or load_params()
    return [p.sensors_mid360_x_m, p.sensors_mid360_y_m, p.sensors_mid360_z_m]


def load_hardware(path: Path | str = HARDWARE_PATH) -> dict[str, Any]:
    """Hardware profile (CAN ids, bitrate, limits) for the bridge's CAN driver."""
    with open(path, encoding="utf-8") as f:
        return yaml.safe_load(f)


__all__ = [
    "ScoutMiniParams",
    "load_params",
    "load_params_raw",
    "load_hardware",
    "T_base_camera",
    "camera_rotation",
    "lidar_mount_xyz",
    "PARAMS_PATH",
    "HARDWARE_PATH",
    "LAUNCH_PATH",
]
