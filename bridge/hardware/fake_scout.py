"""A tiny simulated SCOUT Mini firmware on a python-can bus, for tests and bench checks.

It speaks the same protocol v2 frames as the real base (see :mod:`bridge.hardware.scout_can`):
it accepts the CAN-control-mode request (0x421), obeys motion commands (0x111) only in CAN mode
and while not e-stopped, enforces the 0.5 s command watchdog, moves with acceleration limits
and skid-steer kinematics, and answers with system state (0x211), motion state (0x221) and
wheel odometer (0x311, millimetres) frames every ``feedback_period_s``.

Time is explicit: :meth:`FakeScout.poll` advances the fake to a given time, so a test can drive
the node and the firmware on one simulated clock with no sleeps. :meth:`FakeScout.start` runs
the same loop on the wall clock in a thread (bench checks against the real node process):

    python -m bridge.hardware.fake_scout --interface socketcan --channel vcan0

(``sudo ip link add dev vcan0 type vcan && sudo ip link set vcan0 up`` first.)
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from bridge.geometry import wrap_angle_exact
from bridge.hardware.charging import ChargingConfig, charger_current_a
from bridge.hardware.scout_can import (
    CONTROL_MODE_CAN,
    CONTROL_MODE_RC,
    ODOMETER_UNIT_M,
    VEHICLE_ESTOP,
    VEHICLE_NORMAL,
    ControlModeConfig,
    MotionCommand,
    ProtocolError,
    ScoutCanProtocol,
    open_bus,
)
from bridge.node import Node, NodeIO

log = logging.getLogger(__name__)

SUBSTEP_S = 0.002  # integration step: the watchdog trip time is resolved to 2 ms


FEEDBACK_FRAMES = ("system_state", "motion_state", "odometry", "bms_basic")


def feedback_periods(hw: dict[str, Any]) -> dict[str, float]:
    """Period of each feedback frame from a hardware profile's ``feedback`` section.

    ``period_s`` applies to every frame; ``<frame>_period_s`` (e.g. ``odometry_period_s``)
    overrides one, for a firmware that sends its odometer at another rate.
    """
    fb = hw.get("feedback", {}) or {}
    base = float(fb.get("period_s", 0.02))
    out = {name: float(fb.get(f"{name}_period_s", base)) for name in FEEDBACK_FRAMES}
    for name, period in out.items():
        if not period > 0:
            raise ValueError(f"hardware profile feedback.{name}_period_s={period!r} must be positive")
    return out


class ScoutFirmware:
    """What the base's firmware does with CAN frames, without a bus and without a body.

    CAN-control-mode request (0x421), motion commands (0x111) obeyed only in CAN mode and while
    not e-stopped (clamped to the hardware limits), the 0.5 s command watchdog, and feedback
    frames (0x211 with its rolling count, 0x221, 0x311 in odometer units) each on its own
    period grid. The motion itself comes from whoever owns the body: :class:`FakeScout`
    integrates simple kinematics, the simulated world uses MuJoCo.
    """

    def __init__(
        self,
        *,
        protocol: ScoutCanProtocol | None = None,
        watchdog_s: float = 0.5,
        max_linear_mps: float = 3.0,
        max_angular_radps: float = 2.5,
        periods_s: dict[str, float] | None = None,
        battery_voltage_v: float = 26.4,
        start_in_can_mode: bool = False,
        charging: ChargingConfig | None = None,
    ):
        self.protocol = protocol or ScoutCanProtocol()
        self.watchdog_s = float(watchdog_s)
        self.max_v = float(max_linear_mps)
        self.max_w = float(max_angular_radps)
        self.periods_s = dict(periods_s or dict.fromkeys(FEEDBACK_FRAMES, 0.02))
        self.battery_voltage_v = battery_voltage_v
        self.control_mode = CONTROL_MODE_CAN if start_in_can_mode else CONTROL_MODE_RC
        self.vehicle_state = VEHICLE_NORMAL
        self.error_code = 0
        # The dock: ``charging`` is set by whoever owns the body (the world: both plates touching).
        # The BMS reports the charger's current then; with an owner's ``can_input`` contact, that
        # frame is sent too, on the BMS frame's grid.
        self.charging_config = charging or ChargingConfig()
        self.charging = False
        # command bookkeeping
        self.cmd: tuple[float, float] = (0.0, 0.0)
        self.last_cmd_t: float | None = None
        self.commands_received = 0
        self.commands_ignored = 0
        self.watchdog_trips = 0
        self.watchdog_tripped_at: float | None = None
        self.count = 0  # 0x211 byte 7: +1 per system state frame, modulo 256
        self._next_due: dict[str, float] = {}

    @classmethod
    def from_profile(cls, hardware: str | None = None, **overrides: Any) -> ScoutFirmware:
        """A firmware with the limits, watchdog and feedback rates of a hardware profile."""
        from robots.scout_mini import HARDWARE_PATH, load_hardware

        hw = load_hardware(hardware or HARDWARE_PATH)
        limits = hw["limits"]
        kwargs: dict[str, Any] = {
            "protocol": ScoutCanProtocol(hw["can"]["ids"]),
            "watchdog_s": float(limits["watchdog_s"]),
            "max_linear_mps": float(limits["max_linear_speed_mps"]),
            "max_angular_radps": float(limits["max_angular_speed_radps"]),
            "periods_s": feedback_periods(hw),
            "charging": ChargingConfig.from_dict(hw.get("charging")),
        }
        kwargs.update(overrides)
        return cls(**kwargs)

    def commanded_target(self, t: float) -> tuple[float, float]:
        """What the firmware drives towards at time ``t``: the last command unless the watchdog tripped."""
        if self.vehicle_state != VEHICLE_NORMAL or self.last_cmd_t is None:
            return (0.0, 0.0)
        if t - self.last_cmd_t > self.watchdog_s:
            if self.watchdog_tripped_at is None:
                self.watchdog_tripped_at = self.last_cmd_t + self.watchdog_s
                self.watchdog_trips += 1
            return (0.0, 0.0)
        return self.cmd

    @property
    def watchdog_tripped(self) -> bool:
        return self.watchdog_tripped_at is not None

    def receive(self, frame: can.Message, now: float) -> MotionCommand | None:
        """Take one frame from the host; returns the motion command it obeys now (clamped), if any."""
        try:
            item = self.protocol.decode(frame)
        except ProtocolError as err:
            log.warning("SCOUT firmware: %s", err)
            return None
        if isinstance(item, ControlModeConfig):
            if item.mode == CONTROL_MODE_CAN and self.control_mode != CONTROL_MODE_CAN:
                log.info("SCOUT firmware: CAN control mode enabled")
            self.control_mode = item.mode
        elif isinstance(item, MotionCommand):
            if self.control_mode != CONTROL_MODE_CAN or self.vehicle_state != VEHICLE_NORMAL:
                self.commands_ignored += 1
                return None
            self.commands_received += 1
            v = min(max(item.linear_mps, -self.max_v), self.max_v)
            w = min(max(item.angular_radps, -self.max_w), self.max_w)
            self.cmd, self.last_cmd_t = (v, w), now
            self.watchdog_tripped_at = None
            return MotionCommand(v, w)
        return None

    def feedback(self, now: float, v: float, w: float, left_m: float, right_m: float) -> list[can.Message]:
        """The feedback frames due at ``now`` (each frame type on its own grid from the first call).

        ``v``/``w``: the measured body twist (0x221); ``left_m``/``right_m``: cumulative wheel
        travel, sent in odometer units (0x311). A late call skips missed slots rather than
        bursting, as a firmware's periodic task does.
        """
        p = self.protocol
        out = []
        for name in FEEDBACK_FRAMES:
            if name not in self.periods_s:
                continue  # a frame this firmware does not send (a base without a BMS)
            due = self._next_due.setdefault(name, now)
            if now + 1e-9 < due:
                continue
            period = self.periods_s[name]
            self._next_due[name] = due + period * max(1, math.floor((now - due) / period + 1e-9) + 1)
            if name == "system_state":
                out.append(
                    p.system_state(
                        self.vehicle_state,
                        self.control_mode,
                        self.battery_voltage_v,
                        self.error_code,
                        self.count,
                    )
                )
                self.count = (self.count + 1) & 0xFF
            elif name == "motion_state":
                out.append(p.motion_state(v, w))
            elif name == "bms_basic":
                out.extend(self._charging_frames())
            else:
                out.append(p.odometry(round(left_m / ODOMETER_UNIT_M), round(right_m / ODOMETER_UNIT_M)))
        return out

    def _charging_frames(self) -> list[can.Message]:
        """The BMS summary (and the owner's contact frame, ``can_input``) for the dock's state now."""
        cfg = self.charging_config
        amps = charger_current_a(cfg, self.charging)
        out = [self.protocol.bms_basic(80, 100, self.battery_voltage_v, amps, 25.0)]
        if cfg.source == "can_input" and cfg.input_id is not None:
            data = bytearray(max(cfg.input_byte + 1, 1))
            data[cfg.input_byte] = cfg.input_mask if self.charging else 0
            out.append(can.Message(arbitration_id=cfg.input_id, data=bytes(data), is_extended_id=False))
        return out

    def set_estop(self, on: bool) -> None:
        """Press or release the e-stop: commands are ignored while pressed."""
        self.vehicle_state = VEHICLE_ESTOP if on else VEHICLE_NORMAL
        if on:
            self.cmd, self.last_cmd_t = (0.0, 0.0), None

    def set_remote_control(self) -> None:
        """An operator switches the transmitter to RC: CAN motion commands are ignored from now on."""
        self.control_mode = CONTROL_MODE_RC
        self.cmd, self.last_cmd_t = (0.0, 0.0), None


class FakeScout(ScoutFirmware):
    """Simulated base firmware with simple kinematics on a python-can bus.

    Ground truth (``x``, ``y``, ``yaw``, ``v``, ``w``) is exposed for tests.
    """

    def __init__(
        self,
        channel: str,
        interface: str = "virtual",
        *,
        track_m: float | None = None,
        watchdog_s: float | None = None,
        feedback_period_s: float | None = None,
        max_linear_mps: float | None = None,
        max_angular_radps: float | None = None,
        max_linear_accel_mps2: float | None = None,
        max_angular_accel_radps2: float | None = None,
        battery_voltage_v: float = 26.4,
        start_in_can_mode: bool = False,
        bus: can.BusABC | None = None,
    ):
        from robots.scout_mini import load_hardware, load_params

        hw, p = load_hardware(), load_params()
        limits = hw["limits"]
        periods = feedback_periods(hw)
        if feedback_period_s:
            periods = dict.fromkeys(FEEDBACK_FRAMES, float(feedback_period_s))
        super().__init__(
            protocol=ScoutCanProtocol(hw["can"]["ids"]),
            watchdog_s=float(watchdog_s if watchdog_s is not None else limits["watchdog_s"]),
            max_linear_mps=float(max_linear_mps or limits["max_linear_speed_mps"]),
            max_angular_radps=float(max_angular_radps or limits["max_angular_speed_radps"]),
            periods_s=periods,
            battery_voltage_v=battery_voltage_v,
            start_in_can_mode=start_in_can_mode,
        )
        self.track_m = float(track_m) if track_m is not None else p.wheels_track_m * p.skid_odom_track_factor
        self.feedback_period_s = periods["system_state"]
        self.acc_v = float(max_linear_accel_mps2 or p.motion_max_linear_accel_mps2)
        self.acc_w = float(max_angular_accel_radps2 or p.motion_max_angular_accel_radps2)
        self.bus = bus if bus is not None else open_bus(interface, channel, None)
        self.channel = channel
        # ground truth
        self.x = self.y = self.yaw = 0.0
        self.v = self.w = 0.0
        self.left_m = self.right_m = 0.0
        self.t: float | None = None
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # --- body ---

    def _integrate(self, t0: float, t1: float) -> None:
        t = t0
        while t < t1 - 1e-12:
            dt = min(SUBSTEP_S, t1 - t)
            tv, tw = self.commanded_target(t)
            self.v += min(max(tv - self.v, -self.acc_v * dt), self.acc_v * dt)
            self.w += min(max(tw - self.w, -self.acc_w * dt), self.acc_w * dt)
            half = self.track_m / 2.0
            self.left_m += (self.v - self.w * half) * dt
            self.right_m += (self.v + self.w * half) * dt
            mid = self.yaw + self.w * dt / 2.0
            self.x += self.v * dt * math.cos(mid)
            self.y += self.v * dt * math.sin(mid)
            self.yaw = wrap_angle_exact(self.yaw + self.w * dt)
            t += dt

    def _apply(self, frame: can.Message, now: float) -> None:
        self.receive(frame, now)

    def _send_feedback(self, now: float) -> None:
        for f in self.feedback(now, self.v, self.w, self.left_m, self.right_m):
            try:
                self.bus.send(f, timeout=0.01)
            except can.CanError as err:
                log.warning("fake SCOUT: feedback send failed: %s", err)

    def poll(self, now: float, first: can.Message | None = None) -> None:
        """Advance to ``now``: integrate motion, take every queued frame, send feedback if due."""
        with self._lock:
            if self.t is None:
                self.t = now
            if now > self.t:
                self._integrate(self.t, now)
                self.t = now
            if first is not None:
                self._apply(first, now)
            for _ in range(1000):
                frame = self.bus.recv(timeout=0.0)
                if frame is None:
                    break
                self._apply(frame, now)
            self._send_feedback(now)

    def set_estop(self, on: bool) -> None:
        """Press or release the e-stop: motors stop at once, commands are ignored while pressed."""
        with self._lock:
            super().set_estop(on)
            if on:
                self.v = self.w = 0.0

    def set_remote_control(self) -> None:
        with self._lock:
            super().set_remote_control()

    # --- wall-clock mode ---

    def start(self, clock: Callable[[], float] = time.monotonic) -> FakeScout:
        """Run the firmware loop in a daemon thread on ``clock`` (bench checks, realtime tests)."""
        if self._thread is not None:
            raise RuntimeError("FakeScout already running")
        self._stop.clear()

        def loop() -> None:
            while not self._stop.is_set():
                try:
                    frame = self.bus.recv(timeout=SUBSTEP_S)
                except can.CanError as err:
                    log.error("fake SCOUT: receive failed: %s", err)
                    return
                self.poll(clock(), frame)

        self._thread = threading.Thread(target=loop, name="fake-scout", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self.bus.shutdown()

    def __enter__(self) -> FakeScout:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FakeScoutNode(Node):
    """The simulated firmware as a node: the device end of a ``can_msgs`` carrier (realtime bench runs).

    With ``ScoutBaseNode(interface="can_msgs", channel=...)`` in another process this gives the
    robot's launch description a base to talk to without a robot or a kernel CAN device.
    """

    name = "scout_firmware"
    period_s = 0.01

    def __init__(self, channel: str = "can0", start_in_can_mode: bool = False):
        from bridge.hardware.can_carrier import carrier_ports

        self.channel = channel
        self.start_in_can_mode = start_in_can_mode
        tx, rx = carrier_ports(channel, end="device")
        self.outputs = [tx]  # type: ignore[misc]
        self.inputs = [rx]  # type: ignore[misc]
        self.fake: FakeScout | None = None

    def start(self, io: NodeIO) -> None:
        from bridge.hardware.can_carrier import TopicCanBus

        bus = TopicCanBus(self.channel, io, end="device")
        self.fake = FakeScout(self.channel, bus=bus, start_in_can_mode=self.start_in_can_mode)

    def step(self, io: NodeIO) -> None:
        assert self.fake is not None
        self.fake.poll(io.now)

    def stop(self, io: NodeIO) -> None:
        if self.fake is not None:
            self.fake.bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Simulated SCOUT Mini firmware on a CAN bus (bench checks).")
    parser.add_argument("--interface", default="socketcan", help="python-can interface (socketcan for vcan0)")
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--status-period", type=float, default=1.0, help="seconds between status log lines")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    fake = FakeScout(args.channel, args.interface).start()
    try:
        while True:
            time.sleep(args.status_period)
            log.info(
                "pose (%.3f, %.3f, %.1f deg) v %.3f w %.3f mode %d cmds %d ignored %d watchdog trips %d",
                fake.x,
                fake.y,
                math.degrees(fake.yaw),
                fake.v,
                fake.w,
                fake.control_mode,
                fake.commands_received,
                fake.commands_ignored,
                fake.watchdog_trips,
            )
    except KeyboardInterrupt:
        pass
    finally:
        fake.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
