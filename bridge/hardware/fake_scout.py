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

import can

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

log = logging.getLogger(__name__)

SUBSTEP_S = 0.002  # integration step: the watchdog trip time is resolved to 2 ms


class FakeScout:
    """Simulated base firmware. Ground truth (``x``, ``y``, ``yaw``, ``v``, ``w``) is exposed for tests."""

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
        self.protocol = ScoutCanProtocol(hw["can"]["ids"])
        self.track_m = float(track_m) if track_m is not None else p.wheels_track_m * p.skid_odom_track_factor
        self.watchdog_s = float(watchdog_s if watchdog_s is not None else limits["watchdog_s"])
        self.feedback_period_s = float(feedback_period_s or hw.get("feedback", {}).get("period_s", 0.02))
        self.max_v = float(max_linear_mps or limits["max_linear_speed_mps"])
        self.max_w = float(max_angular_radps or limits["max_angular_speed_radps"])
        self.acc_v = float(max_linear_accel_mps2 or p.motion_max_linear_accel_mps2)
        self.acc_w = float(max_angular_accel_radps2 or p.motion_max_angular_accel_radps2)
        self.battery_voltage_v = battery_voltage_v
        self.bus = bus if bus is not None else open_bus(interface, channel, None)
        self.channel = channel
        self.control_mode = CONTROL_MODE_CAN if start_in_can_mode else CONTROL_MODE_RC
        self.vehicle_state = VEHICLE_NORMAL
        self.error_code = 0
        # ground truth
        self.x = self.y = self.yaw = 0.0
        self.v = self.w = 0.0
        self.left_m = self.right_m = 0.0
        # command bookkeeping
        self.cmd: tuple[float, float] = (0.0, 0.0)
        self.last_cmd_t: float | None = None
        self.commands_received = 0
        self.commands_ignored = 0
        self.watchdog_trips = 0
        self.watchdog_tripped_at: float | None = None
        self.t: float | None = None
        self.next_feedback_t = -math.inf
        self.count = 0
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # --- firmware behaviour ---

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
            self.yaw = math.remainder(self.yaw + self.w * dt, 2 * math.pi)
            t += dt

    def _apply(self, frame: can.Message, now: float) -> None:
        try:
            item = self.protocol.decode(frame)
        except ProtocolError as err:
            log.warning("fake SCOUT: %s", err)
            return
        if isinstance(item, ControlModeConfig):
            if item.mode == CONTROL_MODE_CAN and self.control_mode != CONTROL_MODE_CAN:
                log.info("fake SCOUT: CAN control mode enabled")
            self.control_mode = item.mode
        elif isinstance(item, MotionCommand):
            if self.control_mode != CONTROL_MODE_CAN or self.vehicle_state != VEHICLE_NORMAL:
                self.commands_ignored += 1
                return
            self.commands_received += 1
            v = min(max(item.linear_mps, -self.max_v), self.max_v)
            w = min(max(item.angular_radps, -self.max_w), self.max_w)
            self.cmd, self.last_cmd_t = (v, w), now
            self.watchdog_tripped_at = None

    def _feedback(self) -> None:
        p = self.protocol
        frames = [
            p.system_state(
                self.vehicle_state, self.control_mode, self.battery_voltage_v, self.error_code, self.count
            ),
            p.motion_state(self.v, self.w),
            p.odometry(round(self.left_m / ODOMETER_UNIT_M), round(self.right_m / ODOMETER_UNIT_M)),
        ]
        self.count = (self.count + 1) & 0xFF
        for f in frames:
            try:
                self.bus.send(f, timeout=0.01)
            except can.CanError as err:
                log.warning("fake SCOUT: feedback send failed: %s", err)

    def poll(self, now: float, first: can.Message | None = None) -> None:
        """Advance to ``now``: integrate motion, take every queued frame, send feedback if due."""
        with self._lock:
            if self.t is None:
                self.t = now
                self.next_feedback_t = now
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
            if now + 1e-9 >= self.next_feedback_t:
                self._feedback()
                # stay on the grid; skip missed slots rather than bursting
                k = max(1, math.floor((now - self.next_feedback_t) / self.feedback_period_s + 1e-9) + 1)
                self.next_feedback_t += k * self.feedback_period_s

    def set_estop(self, on: bool) -> None:
        """Press or release the e-stop: motors stop at once, commands are ignored while pressed."""
        with self._lock:
            self.vehicle_state = VEHICLE_ESTOP if on else VEHICLE_NORMAL
            if on:
                self.v = self.w = 0.0
                self.cmd, self.last_cmd_t = (0.0, 0.0), None

    def set_remote_control(self) -> None:
        """An operator switches the transmitter to RC: CAN motion commands are ignored from now on."""
        with self._lock:
            self.control_mode = CONTROL_MODE_RC
            self.cmd, self.last_cmd_t = (0.0, 0.0), None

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
