"""The charging contact from the base: what lets the controller report ``docked`` on the robot.

On hardware docking ends ``docked`` only on the charger's contact signal (``battery_state`` with
``power_supply_status`` CHARGING; ``DockingParams.require_contact``). In simulation the world
publishes it from the MuJoCo plates; on the robot the base node derives it from one of these
sources, chosen in the hardware profile's ``charging`` section or the base node's ``charging``
parameter (docs/hardware.md, "Charging contact"):

* ``bms_current``: the BMS summary frame (0x361). The dock conducts, the charger's current flows
  into the pack: charging while ``charging_current_sign * current`` is at least ``min_current_a``.
  The SDK does not say which sign charging has, so the profile does; check it once on the dock.
* ``can_input``: a frame the owner's own contact input sends on the same bus (a dock-contact
  switch on a microcontroller): charging while ``data[byte] & mask`` is non-zero.
* ``none``: no contact source; the base node publishes no ``battery_state`` (the controller then
  fails a contact-requiring dock as ``no_contact``, never a false ``docked``).

A source that falls silent for ``timeout_s`` gives "unknown": no ``battery_state`` is published
from then on, so a dead BMS is never read as a charger that stays connected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import can

from bridge.hardware.scout_protocol import BmsBasic

SOURCES = ("bms_current", "can_input", "none")


@dataclass(frozen=True)
class ChargingConfig:
    """Where the base node reads the charging contact from (module docstring)."""

    source: str = "bms_current"
    charging_current_sign: int = 1
    """+1: the BMS reports a charging current as positive; -1: as negative."""
    min_current_a: float = 0.5
    """Charging below this many amperes is a trickle or noise, not a dock that conducts."""
    input_id: int | None = None
    """``can_input``: the 11-bit id of the owner's contact frame."""
    input_byte: int = 0
    input_mask: int = 0x01
    timeout_s: float = 1.0
    """No frame of the source for this long: the contact is unknown (nothing published)."""

    def __post_init__(self) -> None:
        where = "charging"
        if self.source not in SOURCES:
            raise ValueError(f"{where}.source: {self.source!r} is not one of {', '.join(SOURCES)}")
        if self.charging_current_sign not in (1, -1):
            raise ValueError(f"{where}.charging_current_sign: {self.charging_current_sign!r} must be 1 or -1")
        if not (math.isfinite(self.min_current_a) and self.min_current_a > 0):
            raise ValueError(f"{where}.min_current_a: {self.min_current_a!r} must be a finite number > 0")
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"{where}.timeout_s: {self.timeout_s!r} must be a finite number of seconds > 0")
        if self.source == "can_input":
            if not isinstance(self.input_id, int) or not 0 <= self.input_id <= 0x7FF:
                raise ValueError(f"{where}.input_id: {self.input_id!r} is not an 11-bit CAN id")
            if not isinstance(self.input_byte, int) or not 0 <= self.input_byte <= 7:
                raise ValueError(f"{where}.input_byte: {self.input_byte!r} must be a byte index 0..7")
            if not isinstance(self.input_mask, int) or not 1 <= self.input_mask <= 0xFF:
                raise ValueError(f"{where}.input_mask: {self.input_mask!r} must be a bit mask 1..255")

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> ChargingConfig:
        """From a profile or parameter mapping; an unknown key is an error naming it."""
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(
                f"charging: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
            )
        return cls(**d)


@dataclass(frozen=True)
class ChargingReading:
    """One reading of the source: what ``battery_state`` carries."""

    charging: bool
    t_s: float
    voltage_v: float | None = None
    current_a: float | None = None
    soc_pct: int | None = None


class ChargingContact:
    """The contact state from the frames the base node reads (:class:`ChargingConfig`)."""

    def __init__(self, config: ChargingConfig):
        self.config = config
        self.reading: ChargingReading | None = None

    def on_bms(self, bms: BmsBasic, now: float) -> ChargingReading | None:
        """A BMS summary frame; the new reading when the source is ``bms_current``."""
        if self.config.source != "bms_current":
            return None
        charging = self.config.charging_current_sign * bms.current_a >= self.config.min_current_a
        self.reading = ChargingReading(charging, now, bms.voltage_v, bms.current_a, bms.soc_pct)
        return self.reading

    def on_frame(self, frame: can.Message, now: float) -> ChargingReading | None:
        """Any frame; the new reading when it is the owner's ``can_input`` frame."""
        c = self.config
        if c.source != "can_input" or frame.is_extended_id or frame.arbitration_id != c.input_id:
            return None
        data = bytes(frame.data)
        if len(data) <= c.input_byte:
            return None
        self.reading = ChargingReading(bool(data[c.input_byte] & c.input_mask), now)
        return self.reading

    def current(self, now: float) -> ChargingReading | None:
        """The newest reading, or None when there is none or it is older than ``timeout_s``."""
        r = self.reading
        if r is None or now - r.t_s > self.config.timeout_s + 1e-9:
            return None
        return r


def charger_current_a(config: ChargingConfig, charging: bool) -> float:
    """The BMS current a simulated base reports: the charger's current with the profile's sign
    while the plates conduct, a small discharge otherwise (the robot's own load)."""
    amps = 2.0 if charging else -0.8
    return config.charging_current_sign * amps
