"""AgileX CAN protocol v2 as the SCOUT Mini speaks it: ids, frame layouts, typed frames.

Frame layouts follow westonrobot/ugv_sdk ``agilex_protocol_v2.h`` / ``agilex_msg_parser_v2.c``
(standard 11-bit ids, 8 data bytes, big-endian integers). Which layouts were checked against
that source is recorded in ``robots/scout_mini/hardware.yaml`` (``verified`` flags); the units
that were not (odometer millimetres, the BMS scales) are marked where they are decoded.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import can

# --- protocol v2 constants ([HDR] = ugv_sdk agilex_protocol_v2.h, [TYP] = agilex_types.h) ---
MOTION_COMMAND_ID = 0x111  # [HDR] CAN_MSG_MOTION_COMMAND_ID
LIGHT_COMMAND_ID = 0x121  # [HDR] CAN_MSG_LIGHT_COMMAND_ID
SYSTEM_STATE_ID = 0x211  # [HDR] CAN_MSG_SYSTEM_STATE_ID
MOTION_STATE_ID = 0x221  # [HDR] CAN_MSG_MOTION_STATE_ID
ODOMETRY_ID = 0x311  # [HDR] CAN_MSG_ODOMETRY_ID
BMS_BASIC_ID = 0x361  # [HDR] CAN_MSG_BMS_BASIC_ID
CTRL_MODE_CONFIG_ID = 0x421  # [HDR] CAN_MSG_CTRL_MODE_CONFIG_ID
ERROR_CLEAR_ID = 0x441  # [HDR] CAN_MSG_STATE_RESET_CONFIG_ID

CONTROL_MODE_RC = 0x00  # [TYP] ControlMode (RC / standby)
CONTROL_MODE_CAN = 0x01
CONTROL_MODE_UART = 0x02
VEHICLE_NORMAL = 0x00  # [TYP] VehicleState
VEHICLE_ESTOP = 0x01
VEHICLE_EXCEPTION = 0x02
LIGHT_CONST_OFF, LIGHT_CONST_ON, LIGHT_BREATH, LIGHT_CUSTOM = 0, 1, 2, 3  # [TYP] LightMode

# Protocol v1 (SCOUT firmware before late 2020) feedback ids, from ugv_sdk's agilex_protocol_v1.h as
# recalled: motion state 0x131, light state 0x141, system state 0x151. UNVERIFIED against a v1 base;
# they only serve to say "this is v1" instead of "no feedback" when such a base answers.
PROTOCOL_V1_FEEDBACK_IDS = frozenset({0x131, 0x141, 0x151})
V1_DETECT_FRAMES = 10  # v1 frames seen with no v2 feedback at all: the base speaks v1

INT16 = struct.Struct(">hhhh")  # four big-endian int16 (motion command / motion state)
ODOM = struct.Struct(">ii")  # two big-endian int32 (left, right wheel odometer)
SYSTEM = struct.Struct(">BBHHBB")  # state, mode, battery 0.1 V, error code, reserved, count
ODOMETER_UNIT_M = 0.001  # UNVERIFIED: manual says mm; ugv_sdk passes the raw int32 through
# [HDR] BmsBasicFrame: SOC %, SOH %, then int16 voltage, current, temperature; [PAR] scales all three
# by 0.1 (V, A, deg C). The sign of the current (charging positive or negative) is NOT in the SDK:
# the charging-contact detector takes it from the hardware profile (bms.charging_current_sign).
BMS = struct.Struct(">BBhhh")  # 8 bytes
BMS_SCALE = 0.1


class ProtocolError(ValueError):
    """A frame that cannot be what its id says (wrong length, value out of range)."""


@dataclass(frozen=True)
class MotionCommand:
    linear_mps: float
    angular_radps: float
    lateral_mps: float = 0.0
    steering_rad: float = 0.0


@dataclass(frozen=True)
class MotionState:
    linear_mps: float
    angular_radps: float
    lateral_mps: float = 0.0
    steering_rad: float = 0.0


@dataclass(frozen=True)
class SystemState:
    vehicle_state: int  # VEHICLE_*
    control_mode: int  # CONTROL_MODE_*
    battery_voltage_v: float
    error_code: int
    count: int = 0


@dataclass(frozen=True)
class WheelOdometry:
    left_raw: int  # int32 odometer counts as sent (mm if the manual is right)
    right_raw: int


@dataclass(frozen=True)
class ControlModeConfig:
    mode: int


@dataclass(frozen=True)
class LightCommand:
    enabled: bool
    front_mode: int
    front_custom: int
    rear_mode: int
    rear_custom: int
    count: int = 0


@dataclass(frozen=True)
class ErrorClear:
    code: int


@dataclass(frozen=True)
class BmsBasic:
    """0x361: the battery management system's summary (sent by bases that have a BMS)."""

    soc_pct: int
    soh_pct: int
    voltage_v: float
    current_a: float
    temperature_c: float


Decoded = (
    MotionCommand
    | MotionState
    | SystemState
    | WheelOdometry
    | ControlModeConfig
    | LightCommand
    | ErrorClear
    | BmsBasic
)


def _scaled_int16(value: float, scale: float, what: str) -> int:
    """Round ``value * scale`` to int16; out-of-range or non-finite values are errors, not wraps.

    ugv_sdk truncates (``(int16_t)(v * 1000)``), which turns 0.3 m/s into 299 mm/s; rounding is
    used here so that the frame says what was meant. Callers clamp to the limits first.
    """
    if not math.isfinite(value):
        raise ProtocolError(f"{what}: non-finite value {value!r}")
    raw = round(value * scale)
    if not -32768 <= raw <= 32767:
        raise ProtocolError(f"{what}: {value!r} does not fit int16 at scale {scale}")
    return raw


def _byte(value: int, what: str) -> int:
    if not 0 <= int(value) <= 255:
        raise ProtocolError(f"{what}: {value!r} is not a byte (0..255)")
    return int(value)


class ScoutCanProtocol:
    """Encode and decode AgileX protocol v2 frames as python-can ``can.Message`` objects.

    Ids default to the protocol's; a hardware profile (``robots/scout_mini/hardware.yaml``,
    ``can.ids``) may override them, so a firmware with shifted ids needs no code change.
    """

    def __init__(self, ids: dict[str, Any] | None = None):
        ids = ids or {}

        def pick(name: str, default: int) -> int:
            entry = ids.get(name)
            if entry is None:
                return default
            value = entry["id"] if isinstance(entry, dict) else entry
            if not isinstance(value, int) or not 0 <= value <= 0x7FF:
                raise ProtocolError(f"hardware profile can.ids.{name}: {value!r} is not an 11-bit CAN id")
            return value

        self.motion_command_id = pick("motion_command", MOTION_COMMAND_ID)
        self.light_command_id = pick("light_command", LIGHT_COMMAND_ID)
        self.system_state_id = pick("system_state", SYSTEM_STATE_ID)
        self.motion_state_id = pick("motion_state", MOTION_STATE_ID)
        self.odometry_id = pick("odometry", ODOMETRY_ID)
        self.ctrl_mode_id = pick("control_mode_select", CTRL_MODE_CONFIG_ID)
        self.error_clear_id = pick("error_clear", ERROR_CLEAR_ID)
        self.bms_basic_id = pick("bms_basic", BMS_BASIC_ID)

    @staticmethod
    def _msg(arbitration_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, dlc=len(data))

    # --- commands (host -> base) ---

    def enable_can_control(self) -> can.Message:
        """0x421 with mode 0x01: what ugv_sdk's ``EnableCommandedMode()`` sends once after connecting."""
        return self._msg(self.ctrl_mode_id, bytes([CONTROL_MODE_CAN, 0, 0, 0, 0, 0, 0, 0]))

    def control_mode(self, mode: int) -> can.Message:
        return self._msg(self.ctrl_mode_id, bytes([_byte(mode, "control mode"), 0, 0, 0, 0, 0, 0, 0]))

    def motion_command(self, linear_mps: float, angular_radps: float) -> can.Message:
        """0x111: linear mm/s, angular 0.001 rad/s, lateral 0, steering 0 (big-endian int16)."""
        lin = _scaled_int16(linear_mps, 1000.0, "motion command linear velocity")
        ang = _scaled_int16(angular_radps, 1000.0, "motion command angular velocity")
        return self._msg(self.motion_command_id, INT16.pack(lin, ang, 0, 0))

    def light_command(
        self,
        front_mode: int,
        front_custom: int = 0,
        rear_mode: int | None = None,
        rear_custom: int = 0,
        count: int = 0,
    ) -> can.Message:
        """0x121 with command control of the lights enabled."""
        rear_mode = front_mode if rear_mode is None else rear_mode
        data = bytes(
            [
                1,
                _byte(front_mode, "front light mode"),
                _byte(front_custom, "front light custom"),
                _byte(rear_mode, "rear light mode"),
                _byte(rear_custom, "rear light custom"),
                0,
                0,
                count & 0xFF,
            ]
        )
        return self._msg(self.light_command_id, data)

    def light_release(self, count: int = 0) -> can.Message:
        """0x121 with command control disabled: the base drives its lights itself again."""
        return self._msg(self.light_command_id, bytes([0, 0, 0, 0, 0, 0, 0, count & 0xFF]))

    def error_clear(self, code: int = 0) -> can.Message:
        """0x441; the meaning of codes is from the manual and not verified (hardware.yaml)."""
        return self._msg(self.error_clear_id, bytes([_byte(code, "error clear code"), 0, 0, 0, 0, 0, 0, 0]))

    # --- feedback (base -> host); encoders exist for the simulated firmware and for tests ---

    def system_state(
        self,
        vehicle_state: int,
        control_mode: int,
        battery_voltage_v: float,
        error_code: int = 0,
        count: int = 0,
    ) -> can.Message:
        battery = round(battery_voltage_v * 10.0)
        if not 0 <= battery <= 0xFFFF:
            raise ProtocolError(f"system state battery voltage {battery_voltage_v!r} out of range")
        data = SYSTEM.pack(
            _byte(vehicle_state, "vehicle state"),
            _byte(control_mode, "control mode"),
            battery,
            int(error_code) & 0xFFFF,
            0,
            count & 0xFF,
        )
        return self._msg(self.system_state_id, data)

    def motion_state(self, linear_mps: float, angular_radps: float) -> can.Message:
        lin = _scaled_int16(linear_mps, 1000.0, "motion state linear velocity")
        ang = _scaled_int16(angular_radps, 1000.0, "motion state angular velocity")
        return self._msg(self.motion_state_id, INT16.pack(lin, ang, 0, 0))

    def odometry(self, left_raw: int, right_raw: int) -> can.Message:
        """0x311 from raw int32 odometer values; wraps modulo 2**32 as a 32-bit counter does."""

        def wrap(v: int) -> int:
            return (int(v) + 2**31) % 2**32 - 2**31

        return self._msg(self.odometry_id, ODOM.pack(wrap(left_raw), wrap(right_raw)))

    def bms_basic(
        self, soc_pct: int, soh_pct: int, voltage_v: float, current_a: float, temperature_c: float
    ) -> can.Message:
        """0x361: SOC and SOH in percent, voltage, current and temperature at 0.1 V / A / deg C."""
        data = BMS.pack(
            _byte(soc_pct, "BMS state of charge"),
            _byte(soh_pct, "BMS state of health"),
            _scaled_int16(voltage_v, 1 / BMS_SCALE, "BMS voltage"),
            _scaled_int16(current_a, 1 / BMS_SCALE, "BMS current"),
            _scaled_int16(temperature_c, 1 / BMS_SCALE, "BMS temperature"),
        )
        return self._msg(self.bms_basic_id, data)

    # --- decoding ---

    def decode(self, msg: can.Message) -> Decoded | None:
        """The typed content of a frame, or None for ids this driver does not use.

        Extended-id, remote and error frames are never protocol v2 frames and give None. A known
        id with the wrong length raises :class:`ProtocolError` naming the id and the length.
        """
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        fid = msg.arbitration_id
        data = bytes(msg.data)

        def need(n: int, name: str) -> None:
            if len(data) < n:
                raise ProtocolError(f"CAN frame 0x{fid:03X} ({name}): {len(data)} data bytes, expected {n}")

        if fid == self.motion_state_id or fid == self.motion_command_id:
            need(8, "motion state" if fid == self.motion_state_id else "motion command")
            lin, ang, lat, steer = INT16.unpack(data[:8])
            cls = MotionState if fid == self.motion_state_id else MotionCommand
            return cls(lin / 1000.0, ang / 1000.0, lat / 1000.0, steer / 1000.0)
        if fid == self.odometry_id:
            need(8, "odometry")
            left, right = ODOM.unpack(data[:8])
            return WheelOdometry(left, right)
        if fid == self.system_state_id:
            need(8, "system state")
            state, mode, battery, error, _, count = SYSTEM.unpack(data[:8])
            return SystemState(state, mode, battery / 10.0, error, count)
        if fid == self.ctrl_mode_id:
            need(1, "control mode config")
            return ControlModeConfig(data[0])
        if fid == self.light_command_id:
            need(8, "light command")
            return LightCommand(bool(data[0]), data[1], data[2], data[3], data[4], data[7])
        if fid == self.error_clear_id:
            need(1, "error clear")
            return ErrorClear(data[0])
        if fid == self.bms_basic_id:
            need(8, "BMS basic")
            soc, soh, volt, amp, temp = BMS.unpack(data[:8])
            return BmsBasic(soc, soh, volt * BMS_SCALE, amp * BMS_SCALE, temp * BMS_SCALE)
        return None


def odometer_delta(new: int, old: int) -> int:
    """Signed difference of two int32 odometer readings, correct across the 2**31 wrap."""
    return (new - old + 2**31) % 2**32 - 2**31
