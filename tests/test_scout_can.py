"""SCOUT Mini CAN adapter: protocol v2 byte layouts, the base node against the simulated firmware.

The node and the fake firmware share one simulated clock (``poll_realtime(t)`` / ``poll(t)``)
over a python-can virtual bus, so every test is deterministic and has no sleeps; a single
wall-clock test checks the threaded fake's watchdog with generous bounds.
"""

from __future__ import annotations

import math
import time
import uuid

import can
import pytest

from bridge import messages as msgs
from bridge.hardware.fake_scout import FakeScout
from bridge.hardware.scout_can import (
    CONTROL_MODE_CAN,
    VEHICLE_NORMAL,
    MotionCommand,
    MotionState,
    ProtocolError,
    ScoutBaseNode,
    ScoutCanProtocol,
    SystemState,
    WheelOdometry,
    odometer_delta,
)
from bridge.node import NodeRuntime
from bridge.transport import QOS, LocalBus

P = ScoutCanProtocol()
DT = 0.01  # simulated poll step; the node steps every 0.02 s


def frame(fid: int, data: list[int]) -> can.Message:
    return can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False)


# --- byte layouts ------------------------------------------------------------------------------


def test_motion_command_bytes_are_big_endian_mm_and_mrad():
    m = P.motion_command(0.3, -0.5)  # 300 = 0x012C, -500 = 0xFE0C
    assert m.arbitration_id == 0x111 and not m.is_extended_id and m.dlc == 8
    assert bytes(m.data) == bytes([0x01, 0x2C, 0xFE, 0x0C, 0, 0, 0, 0])
    m = P.motion_command(1.5, 0.1)  # 1500 = 0x05DC, 100 = 0x0064
    assert bytes(m.data) == bytes([0x05, 0xDC, 0x00, 0x64, 0, 0, 0, 0])
    # 2.01 * 1000 is 2009.9999999999998 in floating point: truncation (as ugv_sdk does) would send 2009.
    assert bytes(P.motion_command(2.01, -1.001).data)[:4] == bytes([0x07, 0xDA, 0xFC, 0x17])  # 2010, -1001
    assert P.decode(P.motion_command(0.3, 0.0)) == MotionCommand(0.3, 0.0)
    assert P.decode(P.motion_command(-0.123, 2.5)) == MotionCommand(-0.123, 2.5)


def test_enable_can_mode_and_light_frames():
    m = P.enable_can_control()
    assert m.arbitration_id == 0x421 and bytes(m.data) == bytes([0x01, 0, 0, 0, 0, 0, 0, 0])
    m = P.light_command(front_mode=3, front_custom=40, rear_mode=1, count=7)
    assert m.arbitration_id == 0x121 and bytes(m.data) == bytes([1, 3, 40, 1, 0, 0, 0, 7])
    assert bytes(P.light_release().data) == bytes(8)


def test_feedback_frames_decode_from_hand_written_bytes():
    # 0x221: linear -250 mm/s = 0xFF06, angular 1000 mrad/s = 0x03E8
    assert P.decode(frame(0x221, [0xFF, 0x06, 0x03, 0xE8, 0, 0, 0, 0])) == MotionState(-0.25, 1.0)
    # 0x311: left 1234567 = 0x0012D687, right -2 = 0xFFFFFFFE
    od = P.decode(frame(0x311, [0x00, 0x12, 0xD6, 0x87, 0xFF, 0xFF, 0xFF, 0xFE]))
    assert od == WheelOdometry(1234567, -2)
    # 0x211: normal, CAN mode, 26.4 V = 264 = 0x0108, error 0x0102, count 5
    st = P.decode(frame(0x211, [0x00, 0x01, 0x01, 0x08, 0x01, 0x02, 0x00, 0x05]))
    assert st == SystemState(VEHICLE_NORMAL, CONTROL_MODE_CAN, 26.4, 0x0102, 5)
    # encoders (used by the fake firmware) give the same bytes back
    assert bytes(P.odometry(1234567, -2).data) == bytes([0x00, 0x12, 0xD6, 0x87, 0xFF, 0xFF, 0xFF, 0xFE])
    assert bytes(P.motion_state(-0.25, 1.0).data) == bytes([0xFF, 0x06, 0x03, 0xE8, 0, 0, 0, 0])
    assert bytes(P.system_state(0, 1, 26.4, 0x0102, 5).data) == bytes([0, 1, 0x01, 0x08, 0x01, 0x02, 0, 5])


def test_bad_frames_and_values_are_rejected_with_the_id():
    with pytest.raises(ProtocolError, match="0x221"):
        P.decode(frame(0x221, [0, 1, 2]))
    assert P.decode(can.Message(arbitration_id=0x221, data=bytes(8), is_extended_id=True)) is None
    assert P.decode(frame(0x251, [0] * 8)) is None  # actuator frames: not used by this driver
    with pytest.raises(ProtocolError, match="non-finite"):
        P.motion_command(math.nan, 0.0)
    with pytest.raises(ProtocolError, match="int16"):
        P.motion_command(40.0, 0.0)
    with pytest.raises(ProtocolError, match="11-bit"):
        ScoutCanProtocol({"motion_command": {"id": 0x1000}})


def test_odometer_delta_survives_the_int32_wrap():
    assert odometer_delta(-(2**31) + 5, 2**31 - 5) == 10
    assert odometer_delta(2**31 - 5, -(2**31) + 5) == -10
    assert P.decode(P.odometry(2**31 + 3, 0)) == WheelOdometry(-(2**31) + 3, 0)


# --- the node against the fake firmware -----------------------------------------------------


class Rig:
    """ScoutBaseNode on a LocalBus + FakeScout + a sniffer, all on one virtual CAN channel."""

    def __init__(self, **node_kwargs):
        self.channel = f"scout-test-{uuid.uuid4().hex}"
        self.sniffer = can.Bus(interface="virtual", channel=self.channel)
        self.fake = FakeScout(self.channel)
        self.node = ScoutBaseNode(interface="virtual", channel=self.channel, **node_kwargs)
        self.bus = LocalBus()
        self.rt = NodeRuntime(self.node, self.bus.transport(), lockstep=False)
        self.put_cmd = self.bus.transport().declare_publisher("scout/cmd_vel", QOS["command"], False)
        self.odom: list = []
        self.bus.transport().subscribe(
            "scout/odom", lambda k, p, t: self.odom.append(msgs.decode(p, msgs.ODOMETRY))
        )
        self.t = 0.0
        self.k = 0
        self.sent: list[tuple[float, int, bytes]] = []  # (sim time, id, data) of host frames

    def run_until(
        self, t_end: float, cmd: tuple[float, float] | None = None, cmd_period_s: float = 0.04
    ) -> None:
        """Advance to ``t_end``; publish ``cmd`` like the controller (every ``cmd_period_s``) if given."""
        every = round(cmd_period_s / DT)
        while self.t < t_end - 1e-9:
            if cmd is not None and self.k % every == 0:
                self.put_cmd(msgs.serialize(msgs.twist(*cmd), msgs.TWIST), 0)
            self.rt.poll_realtime(self.t)
            self.fake.poll(self.t)
            self._sniff()
            self.k += 1
            self.t = self.k * DT

    def _sniff(self) -> None:
        while (f := self.sniffer.recv(timeout=0.0)) is not None:
            if f.arbitration_id in (0x111, 0x421):
                self.sent.append((self.t, f.arbitration_id, bytes(f.data)))

    def motion(self) -> list[tuple[float, MotionCommand]]:
        return [(t, P.decode(frame(fid, list(d)))) for t, fid, d in self.sent if fid == 0x111]

    def close(self) -> None:
        self.rt.shutdown()
        self._sniff()
        self.fake.close()
        self.sniffer.shutdown()


@pytest.fixture
def rig_factory():
    rigs: list[Rig] = []

    def make(**kw) -> Rig:
        rigs.append(Rig(**kw))
        return rigs[-1]

    yield make
    for r in rigs:
        if r.node.bus is not None:
            r.close()
        else:
            r.fake.close()
            r.sniffer.shutdown()


def test_cmd_vel_becomes_50hz_motion_frames_with_the_right_values(rig_factory):
    rig = rig_factory()
    rig.run_until(1.0, cmd=(0.4, 0.3))
    assert rig.sent[0][1] == 0x421 and rig.sent[0][2][0] == CONTROL_MODE_CAN  # CAN mode requested first
    frames = rig.motion()
    # The very first step has seen no feedback yet, so it commands zero; then the command itself.
    assert frames[0][1] == MotionCommand(0.0, 0.0)
    assert all(m == MotionCommand(0.4, 0.3) for _, m in frames[1:])
    assert len(frames) == pytest.approx(1.0 / 0.02, abs=1)
    assert rig.fake.commands_received == len(frames) and rig.fake.commands_ignored == 0
    assert rig.fake.v == pytest.approx(0.4, abs=1e-9) and rig.fake.w == pytest.approx(0.3, abs=1e-9)


def test_commands_are_clamped_to_hardware_and_configured_limits(rig_factory):
    rig = rig_factory()
    rig.run_until(0.2, cmd=(5.0, -9.0))
    assert rig.motion()[-1][1] == MotionCommand(3.0, -2.5)  # hardware.yaml limits
    rig2 = rig_factory(max_linear_mps=0.5, max_angular_radps=1.2)
    rig2.run_until(0.2, cmd=(-0.9, 2.0))
    assert rig2.motion()[-1][1] == MotionCommand(-0.5, 1.2)
    with pytest.raises(ValueError, match="max_linear_mps"):
        ScoutBaseNode(interface="virtual", channel="unused", max_linear_mps=4.0)
    with pytest.raises(ValueError, match="cmd_timeout_s"):
        ScoutBaseNode(interface="virtual", channel="unused", cmd_timeout_s=0.8)


def test_straight_drive_odometry_integrates_to_the_driven_distance(rig_factory):
    rig = rig_factory()
    rig.run_until(2.0, cmd=(0.5, 0.0))
    cruise = rig.odom[-1]
    assert cruise.twist.twist.linear.x == pytest.approx(0.5)  # the base's reported speed (0x221)
    rig.run_until(3.0)  # cmd stale -> zero -> the fake decelerates to rest
    x, y, yaw, v, _ = msgs.odometry_to_tuple(rig.odom[-1])
    assert rig.fake.v == 0.0 and v == 0.0
    # Ground truth of the fake, to the millimetre the odometer resolves.
    assert x == pytest.approx(rig.fake.x, abs=2e-3)
    assert abs(y) < 1e-9 and abs(yaw) < 1e-9
    # Analytically: target 0.5 m/s held from the first non-zero frame to the first zero frame;
    # symmetric accel/decel ramps give distance = v * hold time.
    frames = rig.motion()
    t_on = next(t for t, m in frames if m.linear_mps > 0)
    t_off = next(t for t, m in frames if t > t_on and m.linear_mps == 0)
    assert x == pytest.approx(0.5 * (t_off - t_on), abs=5e-3)
    stamps = [msgs.stamp_s(o.header) for o in rig.odom]
    assert stamps == sorted(stamps) and stamps[-1] == pytest.approx(rig.t - DT, abs=0.021)


def test_turn_odometry_uses_the_track(rig_factory):
    rig = rig_factory()
    rig.run_until(1.5, cmd=(0.0, 0.8))
    rig.run_until(2.5)
    _, _, yaw, _, _ = msgs.odometry_to_tuple(rig.odom[-1])
    assert yaw == pytest.approx(rig.fake.yaw, abs=0.01)
    assert abs(yaw) > 1.0  # it did turn
    # An odometry track twice as wide halves the reported rotation for the same wheel travel.
    wide = rig_factory(odom_track_m=2 * rig.node.track_m)
    wide.run_until(1.5, cmd=(0.0, 0.8))
    wide.run_until(2.5)
    assert msgs.odometry_to_tuple(wide.odom[-1])[2] == pytest.approx(wide.fake.yaw / 2, abs=0.01)


def test_stale_cmd_vel_gives_zero_frames_then_silence(rig_factory):
    rig = rig_factory(cmd_timeout_s=0.25, zero_hold_s=0.2)
    rig.run_until(1.0, cmd=(0.4, 0.0))
    t_last_cmd = rig.t - DT - ((rig.k - 1) % 4) * DT  # time of the last cmd_vel publish
    rig.run_until(2.5)
    frames = rig.motion()
    last_nonzero = max(t for t, m in frames if m.linear_mps != 0)
    zeros_after = [t for t, m in frames if t > last_nonzero]
    assert last_nonzero <= t_last_cmd + 0.25 + 1e-9
    assert all(m == MotionCommand(0.0, 0.0) for t, m in frames if t > last_nonzero)
    assert len(zeros_after) == pytest.approx(0.2 / 0.02, abs=1)
    assert max(zeros_after) <= last_nonzero + 0.25 + 1e-9  # then nothing at all
    assert not [t for t, _ in frames if t > max(zeros_after)]
    # The firmware's watchdog trips 0.5 s after the last (zero) frame; the robot is already at rest.
    assert rig.fake.watchdog_tripped_at == pytest.approx(max(zeros_after) + 0.5, abs=1e-9)
    assert rig.fake.v == 0.0


def test_stop_sends_zero_and_releases_the_bus(rig_factory):
    rig = rig_factory()
    rig.run_until(0.5, cmd=(0.3, 0.2))
    n = len(rig.motion())
    rig.close()
    frames = rig.motion()
    assert len(frames) == n + 1 and frames[-1][1] == MotionCommand(0.0, 0.0)
    assert rig.node.bus is None


def test_no_feedback_or_estop_forces_zero_commands(rig_factory):
    rig = rig_factory(feedback_timeout_s=0.25, estop_release_hold_s=0.5)
    rig.run_until(0.5, cmd=(0.3, 0.0))
    # E-stop: the base reports it, the node sends zero while pressed and for the hold after release.
    rig.fake.set_estop(True)
    rig.run_until(1.0, cmd=(0.3, 0.0))
    t_release = rig.t
    rig.fake.set_estop(False)
    rig.run_until(2.0, cmd=(0.3, 0.0))
    frames = rig.motion()
    during = [m for t, m in frames if 0.55 <= t < t_release + 0.5 - 0.03]
    assert during and all(m == MotionCommand(0.0, 0.0) for m in during)
    assert frames[-1][1] == MotionCommand(0.3, 0.0)  # resumed after the hold
    # Feedback lost (the base stops talking): zero within the feedback timeout, while cmd_vel is live.
    t_lost = rig.t
    while rig.t < t_lost + 0.6:
        rig.put_cmd(msgs.serialize(msgs.twist(0.3, 0.0), msgs.TWIST), 0)
        rig.rt.poll_realtime(rig.t)
        rig._sniff()
        rig.k += 1
        rig.t = rig.k * DT
    late = [m for t, m in rig.motion() if t > t_lost + 0.25 + 0.03]
    assert late and all(m == MotionCommand(0.0, 0.0) for m in late)


@pytest.fixture
def host():
    """A host-side bus on a fresh virtual channel (the role of the robot computer)."""
    name = f"scout-test-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=name)
    bus.name = name
    yield bus
    bus.shutdown()


def test_fake_firmware_obeys_only_can_mode_and_its_watchdog_stops_it(host):
    with FakeScout(host.name) as fake:
        t = 0.0
        host.send(P.motion_command(0.6, 0.0))
        fake.poll(t)
        assert fake.commands_ignored == 1 and fake.last_cmd_t is None  # not in CAN mode yet
        host.send(P.enable_can_control())
        for k in range(50):  # 1 s of commands at 50 Hz
            t = k * 0.02
            host.send(P.motion_command(0.6, 0.0))
            fake.poll(t)
        t_last = t
        speeds = []
        for k in range(1, 101):
            t = t_last + k * 0.01
            fake.poll(t)
            speeds.append((t, fake.v))
        assert fake.watchdog_tripped_at == pytest.approx(t_last + 0.5, abs=1e-9)
        assert all(v == pytest.approx(0.6) for tt, v in speeds if tt <= t_last + 0.5 + 1e-9)
        assert all(v == 0.0 for tt, v in speeds if tt >= t_last + 0.5 + 0.6 / fake.acc_v + 0.003)
        # what it reports on the bus says the same
        states = []
        while (f := host.recv(timeout=0.0)) is not None:
            item = P.decode(f)
            if isinstance(item, MotionState):
                states.append(item.linear_mps)
        assert states[-1] == 0.0 and max(states) == pytest.approx(0.6)


@pytest.mark.integration
def test_threaded_fake_watchdog_on_the_wall_clock(host):
    """Realtime path: the fake runs in its own thread; the host stops commanding and watches 0x221."""
    with FakeScout(host.name).start() as fake:
        host.send(P.enable_can_control())
        t_end = time.monotonic() + 0.4
        while time.monotonic() < t_end:  # 50 Hz commands, paced by receiving feedback
            host.send(P.motion_command(0.3, 0.0))
            deadline = time.monotonic() + 0.02
            while (left := deadline - time.monotonic()) > 0:
                host.recv(timeout=left)
        t_last = time.monotonic()
        first_slower = None
        stopped = None
        deadline = t_last + 3.0
        while stopped is None and time.monotonic() < deadline:
            f = host.recv(timeout=0.1)
            item = None if f is None else P.decode(f)
            if isinstance(item, MotionState):
                now = time.monotonic()
                if first_slower is None and item.linear_mps < 0.3:
                    first_slower = now
                if item.linear_mps == 0.0:
                    stopped = now
        assert stopped is not None, "fake SCOUT never stopped after commands ceased"
        assert fake.watchdog_trips == 1
        assert first_slower - t_last >= 0.5 - 0.03  # not before its watchdog
        assert stopped - t_last < 2.0


def test_launch_robot_description_loads_and_names_match():
    from pathlib import Path

    from bridge.process import load_node_class
    from runtime.launcher import load_launch

    path = Path(__file__).resolve().parents[1] / "robots" / "scout_mini" / "launch_robot.yaml"
    specs = load_launch(path)
    names = {s.name for s in specs}
    assert {"base", "policy", "controller"} <= names
    for s in specs:
        cls = load_node_class(s.node)
        assert cls.name == s.name, f"{path}: node {s.name!r} runs {s.node} named {cls.name!r}"
        if s.name != "policy":  # the policy may need a checkpoint path that only the robot has
            cls(**s.params)
    base = next(s for s in specs if s.name == "base")
    node = ScoutBaseNode(**base.params)
    assert node.interface == "socketcan" and node.channel == "can0" and node.bitrate == 500000


def test_a_protocol_v1_base_is_named_as_such_and_never_commanded(host, caplog):
    node = ScoutBaseNode(interface="virtual", channel=host.name)
    rt = NodeRuntime(node, LocalBus().transport(), lockstep=False)
    put = rt.transport.declare_publisher("scout/cmd_vel", QOS["command"], False)
    with caplog.at_level("ERROR"):
        for k in range(30):
            t = k * 0.02
            host.send(frame(0x151, [0, 1, 0x01, 0x08, 0, 0, 0, k & 0xFF]))  # v1 system state
            host.send(frame(0x131, [0, 0, 0, 0, 0, 0, 0, 0]))  # v1 motion state
            put(msgs.serialize(msgs.twist(0.3, 0.0)), 0)
            rt.poll_realtime(t)
    assert node.protocol_version == 1 and node.last_feedback_t is None
    assert "protocol v1" in caplog.text and "v2 only" in caplog.text
    sent = []
    while (f := host.recv(timeout=0.0)) is not None:
        if f.arbitration_id == 0x111:
            sent.append(P.decode(f))
    assert sent and all(m == MotionCommand(0.0, 0.0) for m in sent)
    assert node.safety_reason(1.0) == "base speaks protocol v1"
    rt.shutdown()


def test_the_system_state_count_reveals_lost_and_repeated_frames(host):
    node = ScoutBaseNode(interface="virtual", channel=host.name)
    rt = NodeRuntime(node, LocalBus().transport(), lockstep=False)
    for k, count in enumerate([7, 8, 9, 12, 12, 13, 255, 0]):  # 2 lost (10, 11), 1 repeat, a clean wrap
        host.send(P.system_state(0, CONTROL_MODE_CAN, 26.4, 0, count))
        rt.poll_realtime(k * 0.02)
    assert node.protocol_version == 2
    assert node.count_gaps == 2 + 241 and node.count_repeats == 1  # 13 -> 255 skips 241
    rt.shutdown()


def test_bench_seams_fake_firmware_in_process_and_a_log_of_every_frame(tmp_path):
    """``fake_firmware`` answers on the node's own virtual bus; ``frame_log`` holds both directions,
    the exit path's zero frame included; ``fake_firmware`` refuses a bus a real base could be on."""
    log_path = tmp_path / "can0.log"
    base = ScoutBaseNode(
        interface="virtual", channel=f"bench-{uuid.uuid4().hex}", fake_firmware=True, frame_log=str(log_path)
    )
    bus = LocalBus()
    rt = NodeRuntime(base, bus.transport(), lockstep=False)
    put_cmd = bus.transport().declare_publisher("scout/cmd_vel", QOS["command"], False)
    deadline = time.monotonic() + 30.0
    try:
        # Wall clock: the firmware's thread runs on it. Until it has obeyed a command and reported it.
        while base.motion is None or base.motion.linear_mps < 0.05:
            assert time.monotonic() < deadline, "the in-process firmware never moved"
            put_cmd(msgs.serialize(msgs.twist(0.3, 0.0)), 0)
            rt.poll_realtime(time.time())
            time.sleep(0.01)
        fake = base.fake
        assert fake is not None and fake.control_mode == CONTROL_MODE_CAN and fake.commands_received > 0
    finally:
        rt.shutdown()
    assert base.fake is None  # closed with the node
    frames = list(can.LogReader(str(log_path)))
    ids = {f.arbitration_id for f in frames}
    assert {0x421, 0x111, 0x211, 0x221, 0x311} <= ids  # host and firmware frames alike
    motion = [f for f in frames if f.arbitration_id == 0x111]
    assert bytes(motion[-1].data) == bytes(8)  # the exit path's zero is logged
    with pytest.raises(ValueError, match="fake_firmware needs interface 'virtual'"):
        ScoutBaseNode(interface="socketcan", channel="can0", fake_firmware=True)
    with pytest.raises(ValueError, match="frame_log"):
        ScoutBaseNode(interface="can_msgs", channel="can0", frame_log=str(log_path))
