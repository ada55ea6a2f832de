"""AgileX SCOUT Mini over CAN: protocol v2 frames and the base adapter node.

The base adapter is the one box that differs between simulation and the real robot: in
simulation the world process publishes ``odom`` and obeys ``cmd_vel``; on hardware
:class:`ScoutBaseNode` does, by talking AgileX CAN protocol v2 to the base through
python-can. The policy and controller processes cannot tell the difference.

The frames themselves are :mod:`bridge.hardware.scout_protocol` (re-exported here); the
charging contact the controller needs to report ``docked`` is :mod:`bridge.hardware.charging`.

Safety, in this order (docs/hardware.md): the base's own 0.5 s command watchdog; this node
sends zero and then goes silent when its ``cmd_vel`` input goes stale (0.25 s by default, so it
acts before the base's watchdog); zero on every exit path (``stop()``); zero while the base
reports e-stop/exception or its feedback is lost, and for a hold time after an e-stop clears.
"""

from __future__ import annotations

import json
import logging
import math
from math import nan
from typing import Any, ClassVar

import can

from bridge import messages as msgs
from bridge.geometry import wrap_angle_exact
from bridge.hardware.can_carrier import INTERFACE as CARRIER_INTERFACE
from bridge.hardware.can_carrier import TopicCanBus, carrier_ports
from bridge.hardware.charging import ChargingConfig, ChargingContact, ChargingReading
from bridge.hardware.scout_protocol import (
    CONTROL_MODE_CAN,
    CONTROL_MODE_RC,
    ODOMETER_UNIT_M,
    PROTOCOL_V1_FEEDBACK_IDS,
    V1_DETECT_FRAMES,
    VEHICLE_ESTOP,
    VEHICLE_EXCEPTION,
    VEHICLE_NORMAL,
    BmsBasic,
    ControlModeConfig,
    ErrorClear,
    LightCommand,
    MotionCommand,
    MotionState,
    ProtocolError,
    ScoutCanProtocol,
    SystemState,
    WheelOdometry,
    odometer_delta,
)
from bridge.node import Input, Node, NodeIO, Output

log = logging.getLogger(__name__)


def open_bus(interface: str, channel: str, bitrate: int | None, io: NodeIO | None = None) -> can.BusABC:
    """A python-can bus; ``virtual`` for tests and bench checks, ``socketcan`` on the robot,
    ``can_msgs`` for frames carried on the node's topics (:mod:`bridge.hardware.can_carrier`;
    needs the node's ``io``).

    The error names the interface and channel, because the usual cause on the robot is a
    CAN link that was not brought up (``ip link set can0 up type can bitrate 500000``).
    """
    if interface == CARRIER_INTERFACE:
        if io is None:
            raise RuntimeError(f"CAN interface {CARRIER_INTERFACE!r} is carried by a node and needs its io")
        return TopicCanBus(channel, io, end="host")
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if bitrate and interface not in ("virtual", "socketcan"):
        kwargs["bitrate"] = int(bitrate)  # socketcan takes the bitrate from `ip link`
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError) as err:
        raise RuntimeError(
            f"cannot open CAN bus interface={interface!r} channel={channel!r}: {err}. "
            f"On the robot: sudo ip link set {channel} up type can bitrate {bitrate or 500000}"
        ) from err


# --- the base adapter node -----------------------------------------------------------------


def _hardware_profile(path: str | None) -> dict[str, Any]:
    from robots.scout_mini import HARDWARE_PATH, load_hardware

    return load_hardware(path or HARDWARE_PATH)


def _default_odom_track_m() -> float:
    """Geometric track times the odometry track factor: what the simulated base's odometry uses.

    Using the same effective track on hardware keeps the controller's EKF tuning valid; the
    right value for a real floor is calibrated with an in-place turn (docs/hardware.md).
    """
    from robots.scout_mini import load_params

    p = load_params()
    return p.wheels_track_m * p.skid_odom_track_factor


class ScoutBaseNode(Node):
    """Real-robot base adapter: ``cmd_vel`` -> 0x111 frames, CAN feedback -> ``odom``.

    Runs in realtime mode; ``io.now`` is robot time and stamps the published odometry.
    Commands go out on the step grid (``period_s``, 50 Hz as ugv_sdk); a command frame is sent
    only while ``cmd_vel`` is fresh, then ``zero_hold_s`` of zero frames, then nothing, so an
    operator's remote control is not fought by a stale zero stream.

    Bench parameters (no robot; never on the robot): ``fake_firmware`` runs
    :class:`bridge.hardware.fake_scout.FakeScout` in this process on the same ``virtual`` bus, so the
    unchanged launch description has a base to talk to (``cosim robot up --fake-base``);
    ``frame_log`` writes every frame on the bus, both directions, to a python-can log file (format
    by suffix: ``.log`` is candump's ``-l`` format, ``.asc``, ``.blf``, ``.csv``), the exit path's
    zero frame included. ``frame_log`` also works on ``socketcan``.
    """

    name = "base"
    period_s = 0.02
    outputs: ClassVar[list[Output]] = [
        Output("odom", msgs.ODOMETRY),
        Output("base/state", msgs.STRING),
        # The charging contact (bridge.hardware.charging): CHARGING while the dock conducts.
        Output("battery_state", msgs.BATTERY_STATE, qos="sensor"),
    ]

    def __init__(
        self,
        interface: str | None = None,
        channel: str | None = None,
        bitrate: int | None = None,
        hardware: str | None = None,
        cmd_timeout_s: float = 0.25,
        zero_hold_s: float = 0.2,
        feedback_timeout_s: float = 0.25,
        estop_release_hold_s: float = 1.0,
        max_linear_mps: float | None = None,
        max_angular_radps: float | None = None,
        odom_track_m: float | None = None,
        state_period_s: float = 0.5,
        enable_can_control: bool = True,
        fake_firmware: bool = False,
        frame_log: str | None = None,
        charging: dict[str, Any] | None = None,
    ):
        hw = _hardware_profile(hardware)
        # The charging contact: the profile's section, each key the launch file gives overriding it.
        self.charging = ChargingConfig.from_dict({**(hw.get("charging") or {}), **(charging or {})})
        can_cfg, limits = hw.get("can", {}), hw.get("limits", {})
        self.interface = interface or "socketcan"
        self.channel = channel or str(can_cfg.get("interface", "can0"))
        self.bitrate = int(bitrate or can_cfg.get("bitrate", 500000))
        self.protocol = ScoutCanProtocol(can_cfg.get("ids"))
        self.watchdog_s = float(limits.get("watchdog_s", 0.5))
        hw_v, hw_w = float(limits["max_linear_speed_mps"]), float(limits["max_angular_speed_radps"])
        for what, user, hard in (
            ("max_linear_mps", max_linear_mps, hw_v),
            ("max_angular_radps", max_angular_radps, hw_w),
        ):
            if user is not None and not 0 < float(user) <= hard:
                raise ValueError(f"ScoutBaseNode: {what}={user!r} must be in (0, {hard}] (hardware limit)")
        self.max_v = hw_v if max_linear_mps is None else float(max_linear_mps)
        self.max_w = hw_w if max_angular_radps is None else float(max_angular_radps)
        for what, value in (("cmd_timeout_s", cmd_timeout_s), ("feedback_timeout_s", feedback_timeout_s)):
            if not 0 < float(value) <= self.watchdog_s:
                raise ValueError(
                    f"ScoutBaseNode: {what}={value!r} must be in (0, {self.watchdog_s}] (watchdog)"
                )
        for what, value in (("zero_hold_s", zero_hold_s), ("estop_release_hold_s", estop_release_hold_s)):
            if not float(value) >= 0:
                raise ValueError(f"ScoutBaseNode: {what}={value!r} must be >= 0")
        self.cmd_timeout_s = float(cmd_timeout_s)
        self.zero_hold_s = float(zero_hold_s)
        self.feedback_timeout_s = float(feedback_timeout_s)
        self.estop_release_hold_s = float(estop_release_hold_s)
        self.state_period_s = float(state_period_s)
        self.enable_can_control = bool(enable_can_control)
        self.track_m = float(odom_track_m) if odom_track_m is not None else _default_odom_track_m()
        if not self.track_m > 0:
            raise ValueError(f"ScoutBaseNode: odom_track_m={odom_track_m!r} must be positive")
        # Twist has no header: its time is when the runtime revealed it, i.e. our own clock.
        self.inputs = [  # type: ignore[misc]
            Input("cmd_vel", msgs.TWIST, staleness_s=self.cmd_timeout_s, queue_size=4),
            # Latched software e-stop: every message counts (a press between two steps is not lost).
            Input("estop", msgs.BOOL, queue_size=64),
        ]
        if self.interface == CARRIER_INTERFACE:
            # The CAN frames themselves travel as can_msgs/Frame topics of this node.
            tx, rx = carrier_ports(self.channel, end="host")
            self.outputs = [*type(self).outputs, tx]  # type: ignore[misc]
            self.inputs.append(rx)
        # Bench seams (docs/hardware.md, "Bench checks"): a simulated firmware in this process on the
        # same python-can virtual bus, and a log of every frame on the bus (candump -l and friends).
        self.fake_firmware = bool(fake_firmware)
        if self.fake_firmware and self.interface != "virtual":
            raise ValueError(
                f"ScoutBaseNode: fake_firmware needs interface 'virtual' (a bus no real base is on), "
                f"got {self.interface!r}"
            )
        self.frame_log = str(frame_log) if frame_log else None
        if self.frame_log and self.interface == CARRIER_INTERFACE:
            raise ValueError(
                "ScoutBaseNode: frame_log reads the bus as a second listener, which a can_msgs carrier "
                "has not; record its topics instead (cosim robot record)"
            )
        self.bus: can.BusABC | None = None
        self.fake: Any = None  # bridge.hardware.fake_scout.FakeScout when fake_firmware
        self._log_bus: can.BusABC | None = None
        self._log_writer: Any = None
        self._reset_state()

    def _reset_state(self) -> None:
        self.mode = "silent"  # active | stopping | silent | estop
        self.estop_latched = False
        self.stop_until = -math.inf
        self.last_sent: tuple[float, float] | None = None
        self.frames_sent = 0
        self.send_errors = 0
        self.decode_errors = 0
        self.protocol_version: int | None = None  # 2 once v2 feedback arrived, 1 if only v1 frames do
        self.v1_frames = 0
        self.count_gaps = 0  # 0x211 frames lost (rolling count skipped ahead)
        self.count_repeats = 0  # 0x211 frames with the count of the previous one (firmware stuck?)
        self.system: SystemState | None = None
        self.motion: MotionState | None = None
        self.contact = ChargingContact(self.charging)
        self.motion_t = -math.inf
        self.last_feedback_t: float | None = None
        self.unsafe_until = -math.inf
        self.odom_ref: tuple[int, int] | None = None
        self.odom_prev: tuple[int, int] | None = None
        self.odom_prev_t = -math.inf
        self.pose = [0.0, 0.0, 0.0]
        self._odom_rate = (0.0, 0.0)
        self.next_state_t = -math.inf
        self._warned: dict[str, float] = {}

    # --- helpers ---

    def _warn(self, io: NodeIO, key: str, text: str, *args: Any, level: int = logging.WARNING) -> None:
        """Log a condition at most every 2 s (a 50 Hz loop must not flood the journal)."""
        last = self._warned.get(key, -math.inf)
        if io.now - last >= 2.0:
            self._warned[key] = io.now
            io.log.log(level, text, *args)

    def _send(self, io: NodeIO, msg: can.Message) -> bool:
        if self.bus is None:
            return False
        try:
            self.bus.send(msg, timeout=0.005)
        except can.CanError as err:  # no ACK (base off), TX buffer full, link down
            self.send_errors += 1
            self._warn(
                io,
                "send",
                "CAN send on %s failed (%d so far): %s",
                self.channel,
                self.send_errors,
                err,
                level=logging.ERROR,
            )
            return False
        self.frames_sent += 1
        return True

    def clamp(self, v: float, w: float) -> tuple[float, float]:
        return (min(max(v, -self.max_v), self.max_v), min(max(w, -self.max_w), self.max_w))

    # --- lifecycle ---

    def start(self, io: NodeIO) -> None:
        self._reset_state()
        if self.fake_firmware:
            from bridge.hardware.fake_scout import FakeScout

            # Listening before our CAN-mode request goes out, as a powered-on base is.
            self.fake = FakeScout(self.channel, self.interface).start()
            io.log.warning(
                "fake_firmware: a simulated SCOUT firmware answers on %s, not a robot", self.channel
            )
        if self.frame_log:
            # A second listener on the bus sees both directions (socketcan loops our own frames back
            # to other sockets; a virtual bus delivers to every other instance on the channel).
            self._log_bus = open_bus(self.interface, self.channel, self.bitrate)
            self._log_writer = can.Logger(self.frame_log)
            io.log.info("logging every frame on %s to %s", self.channel, self.frame_log)
        self.bus = open_bus(self.interface, self.channel, self.bitrate, io=io)
        io.log.info(
            "SCOUT base on %s:%s, limits %.2f m/s %.2f rad/s, odom track %.4f m",
            self.interface,
            self.channel,
            self.max_v,
            self.max_w,
            self.track_m,
        )
        if self.enable_can_control:
            self._send(io, self.protocol.enable_can_control())

    def stop(self, io: NodeIO) -> None:
        """Zero velocity on every exit path, then release the bus."""
        if self.bus is None:
            return
        try:
            self._send(io, self.protocol.motion_command(0.0, 0.0))
            self.last_sent = (0.0, 0.0)
            self.mode = "silent"
        finally:
            try:
                self.bus.shutdown()
            except Exception:  # already gone
                io.log.exception("CAN bus shutdown failed")
            self.bus = None
            self._close_bench(io)

    def _log_frames(self, wait_s: float = 0.0) -> None:
        """Write every frame the log listener has seen so far (``frame_log``)."""
        if self._log_bus is None or self._log_writer is None:
            return
        for _ in range(4000):
            frame = self._log_bus.recv(timeout=wait_s)
            if frame is None:
                break
            self._log_writer.on_message_received(frame)

    def _close_bench(self, io: NodeIO) -> None:
        """Flush and close the frame log (the exit path's zero frame included), stop the fake firmware."""
        try:
            self._log_frames(wait_s=0.02)  # socketcan's loopback is not synchronous
        except Exception:
            io.log.exception("CAN frame log: reading the last frames failed")
        for what, close in (
            ("frame log", getattr(self._log_writer, "stop", None)),
            ("frame log bus", getattr(self._log_bus, "shutdown", None)),
            ("fake firmware", getattr(self.fake, "close", None)),
        ):
            if close is not None:
                try:
                    close()
                except Exception:
                    io.log.exception("closing the %s failed", what)
        self._log_writer = self._log_bus = self.fake = None

    # --- feedback ---

    def _drain(self, io: NodeIO) -> bool:
        """Read every queued frame; True if a new odometer reading arrived."""
        assert self.bus is not None
        new_odom = False
        for _ in range(2000):  # bounded: a flooded bus must not stall the command loop
            try:
                frame = self.bus.recv(timeout=0.0)
            except can.CanError as err:
                self._warn(io, "recv", "CAN receive on %s failed: %s", self.channel, err, level=logging.ERROR)
                break
            if frame is None:
                break
            reading = self.contact.on_frame(frame, io.now)
            if reading is not None:
                self._publish_battery(io, reading)
                continue
            try:
                item = self.protocol.decode(frame)
            except ProtocolError as err:
                self.decode_errors += 1
                self._warn(io, "decode", "%s (%d bad frames so far)", err, self.decode_errors)
                continue
            if item is None and frame.arbitration_id in PROTOCOL_V1_FEEDBACK_IDS and not frame.is_extended_id:
                self._on_v1_frame(io)
                continue
            if item is None or isinstance(item, (MotionCommand, ControlModeConfig, LightCommand, ErrorClear)):
                continue  # our own frames (other host tools) and frames we do not use
            if self.protocol_version != 2:
                self.protocol_version = 2
                io.log.info("base speaks AgileX CAN protocol v2")
            self.last_feedback_t = io.now
            if isinstance(item, SystemState):
                self._on_system_state(io, item)
            elif isinstance(item, MotionState):
                self.motion, self.motion_t = item, io.now
            elif isinstance(item, WheelOdometry):
                new_odom |= self._on_odometry(io, item)
            elif isinstance(item, BmsBasic):
                reading = self.contact.on_bms(item, io.now)
                if reading is not None:
                    self._publish_battery(io, reading)
        return new_odom

    def _publish_battery(self, io: NodeIO, r: ChargingReading) -> None:
        """``battery_state`` from a fresh contact reading (none at all once the source is silent)."""
        voltage = r.voltage_v
        if voltage is None:
            voltage = self.system.battery_voltage_v if self.system is not None else nan
        io.publish(
            "battery_state",
            msgs.battery_state(
                io.now,
                r.charging,
                voltage=voltage,
                percentage=nan if r.soc_pct is None else r.soc_pct / 100.0,
                current=nan if r.current_a is None else r.current_a,
            ),
        )

    def _on_v1_frame(self, io: NodeIO) -> None:
        self.v1_frames += 1
        if self.protocol_version is None and self.v1_frames >= V1_DETECT_FRAMES:
            self.protocol_version = 1
            io.log.error(
                "the base on %s speaks AgileX CAN protocol v1 (feedback 0x131/0x151; firmware before late "
                "2020): this driver speaks v2 only and will command nothing. Update the base firmware to "
                "protocol v2 (AgileX service), or use ugv_sdk's v1 driver.",
                self.channel,
            )
            self._publish_state(io, "protocol v1 base: unsupported")

    def _check_count(self, io: NodeIO, prev: SystemState | None, st: SystemState) -> None:
        """0x211 byte 7 counts up by one per frame: a skip is lost frames, a repeat a stuck sender."""
        if prev is None:
            return
        step = (st.count - prev.count) & 0xFF
        if step == 1:
            return
        if step == 0:
            self.count_repeats += 1
            self._warn(
                io,
                "count_repeat",
                "0x211 count repeated (%d so far): base firmware stuck?",
                self.count_repeats,
            )
        else:
            self.count_gaps += step - 1
            self._warn(
                io, "count_gap", "0x211 count skipped %d frame(s) (%d lost so far)", step - 1, self.count_gaps
            )

    def _on_system_state(self, io: NodeIO, st: SystemState) -> None:
        prev = self.system
        self._check_count(io, prev, st)
        self.system = st
        if st.vehicle_state != VEHICLE_NORMAL:
            self.unsafe_until = io.now + self.estop_release_hold_s
            if prev is None or prev.vehicle_state != st.vehicle_state:
                names = {VEHICLE_ESTOP: "E-STOP", VEHICLE_EXCEPTION: "EXCEPTION"}
                what = names.get(st.vehicle_state, "unknown")
                io.log.error(
                    "base reports vehicle state %s (0x%02X), error code 0x%04X: sending zero",
                    what,
                    st.vehicle_state,
                    st.error_code,
                )
        elif prev is not None and prev.vehicle_state != VEHICLE_NORMAL:
            io.log.warning("base back to normal; holding zero for %.1f s", self.estop_release_hold_s)
        if st.control_mode != CONTROL_MODE_CAN and self.mode == "active":
            self._warn(
                io,
                "mode",
                "base is in control mode %d, not CAN (1): commands are ignored by the base "
                "(remote control on? SWB switch?)",
                st.control_mode,
            )

    def _on_odometry(self, io: NodeIO, od: WheelOdometry) -> bool:
        raw = (od.left_raw, od.right_raw)
        if self.odom_prev is None:
            self.odom_ref = self.odom_prev = raw
            self.odom_prev_t = io.now
            return True
        dl = odometer_delta(raw[0], self.odom_prev[0]) * ODOMETER_UNIT_M
        dr = odometer_delta(raw[1], self.odom_prev[1]) * ODOMETER_UNIT_M
        dt = max(io.now - self.odom_prev_t, self.period_s)
        # A wheel cannot move faster than ~2x top speed; a bigger jump is a firmware reset/glitch.
        limit = 2.0 * self.max_v * dt + 0.05
        if abs(dl) > limit or abs(dr) > limit:
            self._warn(io, "odom_jump", "odometer jump (%.3f, %.3f) m in %.3f s: re-anchoring", dl, dr, dt)
            self.odom_prev, self.odom_prev_t = raw, io.now
            return False
        ds, dyaw = (dl + dr) / 2.0, (dr - dl) / self.track_m
        x, y, yaw = self.pose
        mid = yaw + dyaw / 2.0  # midpoint integration: exact for constant-curvature segments up to O(dyaw^3)
        self.pose = [x + ds * math.cos(mid), y + ds * math.sin(mid), wrap_angle_exact(yaw + dyaw)]
        self.odom_prev, self.odom_prev_t = raw, io.now
        self._odom_rate = (ds / dt, dyaw / dt)
        return True

    def _publish_odom(self, io: NodeIO) -> None:
        fresh_motion = self.motion is not None and io.now - self.motion_t <= 2 * self.period_s + 1e-9
        if fresh_motion:
            v, w = self.motion.linear_mps, self.motion.angular_radps  # type: ignore[union-attr]
        else:
            v, w = self._odom_rate
        io.publish(
            "odom",
            msgs.odometry(
                io.now,
                *self.pose,
                v,
                w,
                pose_cov_diag=(1e-3, 1e-3, 1e6, 1e6, 1e6, 5e-3),
                twist_cov_diag=(1e-3, 1e-3, 1e6, 1e6, 1e6, 4e-3),
            ),
        )

    def _publish_state(self, io: NodeIO, reason: str) -> None:
        st = self.system
        info = {
            "t": round(io.now, 3),
            "mode": self.mode,
            "reason": reason,
            "estop": self.estop_latched,
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "decode_errors": self.decode_errors,
            "protocol_version": self.protocol_version,
            "count_gaps": self.count_gaps,
            "count_repeats": self.count_repeats,
            "last_cmd": self.last_sent,
            "vehicle_state": None if st is None else st.vehicle_state,
            "control_mode": None if st is None else st.control_mode,
            "battery_v": None if st is None else st.battery_voltage_v,
            "error_code": None if st is None else st.error_code,
            "charging": None if (r := self.contact.current(io.now)) is None else r.charging,
            "charging_source": self.charging.source,
        }
        io.publish("base/state", msgs.string(json.dumps(info)))

    # --- the step ---

    def safety_reason(self, now: float) -> str | None:
        """Why commands must be zero now, or None when motion is allowed."""
        if self.last_feedback_t is None:
            return (
                "base speaks protocol v1" if self.protocol_version == 1 else "no feedback from the base yet"
            )
        if now - self.last_feedback_t > self.feedback_timeout_s:
            return f"no feedback for {now - self.last_feedback_t:.2f} s"
        if self.system is not None and self.system.vehicle_state != VEHICLE_NORMAL:
            return f"vehicle state {self.system.vehicle_state}"
        if now < self.unsafe_until:
            return "holding zero after e-stop/exception"
        return None

    def _software_estop(self, io: NodeIO) -> None:
        """``estop`` (std_msgs/Bool): ``true`` latches, only an explicit ``false`` releases.

        Latched means a publisher that goes away does not release it. After a release the node
        holds zero for ``estop_release_hold_s`` like after the base's own e-stop, so the robot does
        not lurch into a command from before.
        """
        for msg in io.take("estop"):
            if msg.data and not self.estop_latched:
                self.estop_latched = True
                io.log.error("software e-stop (estop) latched: sending zero until it is released")
                self._publish_state(io, "software e-stop")
            elif not msg.data and self.estop_latched:
                self.estop_latched = False
                self.unsafe_until = io.now + self.estop_release_hold_s
                io.log.warning("software e-stop released; holding zero for %.1f s", self.estop_release_hold_s)
                self.mode = "silent"

    def step(self, io: NodeIO) -> None:
        if self.bus is None:
            return
        if self._drain(io):
            self._publish_odom(io)
        if self.last_feedback_t is not None and io.now - self.last_feedback_t > self.feedback_timeout_s:
            self._warn(
                io,
                "feedback",
                "no CAN feedback from the base on %s for %.2f s",
                self.channel,
                io.now - self.last_feedback_t,
                level=logging.ERROR,
            )
        self._software_estop(io)
        cmd = io.latest("cmd_vel")
        reason = None
        if self.estop_latched:
            # Zero on every step while latched (not silence): the base holds still whatever else
            # is on the bus, and its watchdog never has to.
            v, w, reason = 0.0, 0.0, "software e-stop"
            self.mode = "estop"
        elif cmd is not None:
            if self.mode != "active":
                io.log.info("cmd_vel live: commanding the base")
            self.mode = "active"
            v, w = self.clamp(cmd.linear.x, cmd.angular.z)
            reason = self.safety_reason(io.now)
            if reason is not None:
                v, w = 0.0, 0.0
                self._warn(io, "unsafe", "sending zero: %s", reason)
        else:
            v, w = 0.0, 0.0
            if self.mode == "active":
                io.log.warning(
                    "cmd_vel stale (> %.2f s): sending zero for %.2f s, then silence",
                    self.cmd_timeout_s,
                    self.zero_hold_s,
                )
                self.mode, self.stop_until = "stopping", io.now + self.zero_hold_s
                # Said at once, not at the next periodic state: a supervisor reports a lost
                # controller from it (cosim robot dock).
                self._publish_state(io, "cmd_vel stale")
            if self.mode == "stopping" and io.now + 1e-9 >= self.stop_until:
                self.mode = "silent"
        if self.mode != "silent" and self._send(io, self.protocol.motion_command(v, w)):
            self.last_sent = (v, w)
        self._log_frames()
        if io.now >= self.next_state_t:
            self.next_state_t = io.now + self.state_period_s
            self._publish_state(io, reason or "")


__all__ = [
    "ScoutCanProtocol",
    "BmsBasic",
    "ScoutBaseNode",
    "ProtocolError",
    "MotionCommand",
    "MotionState",
    "SystemState",
    "WheelOdometry",
    "ControlModeConfig",
    "LightCommand",
    "ErrorClear",
    "odometer_delta",
    "open_bus",
    "ODOMETER_UNIT_M",
    "CONTROL_MODE_CAN",
    "CONTROL_MODE_RC",
    "VEHICLE_NORMAL",
    "VEHICLE_ESTOP",
    "VEHICLE_EXCEPTION",
]
