"""CAN in the loop: the robot's base node on frames carried as can_msgs/Frame, the world as a SCOUT.

The carrier must be transparent (the bytes on it are the protocol's), the base node must behave on
it exactly as on a python-can virtual bus, and the world's virtual SCOUT must map frame timing onto
ticks as documented in ``cosim.sim.virtual_base``: feedback of t_k sent at tick k, the base's commands
of tick k applied at tick k+1, and the whole a function of the tick count.
"""

from __future__ import annotations

import struct
import uuid

import can
import pytest

from bridge import messages as msgs
from bridge.hardware.can_carrier import carrier_topics, frame_to_msg, msg_to_frame
from bridge.hardware.fake_scout import FakeScout, FakeScoutNode, ScoutFirmware
from bridge.hardware.scout_can import (
    CONTROL_MODE_CAN,
    BmsBasic,
    MotionCommand,
    ScoutBaseNode,
    ScoutCanProtocol,
    SystemState,
    WheelOdometry,
)
from bridge.node import Input, Node, NodeIO, NodeRuntime, Output
from bridge.transport import QOS, LocalBus

P = ScoutCanProtocol()
DT = 0.01


def _cdr_frame(sec: int, nanosec: int, fid: int, data: bytes) -> bytes:
    """can_msgs/Frame CDR written out by hand: header (stamp, empty frame_id), id, 3 flags, dlc, data[8]."""
    body = struct.pack("<iI", sec, nanosec) + struct.pack("<I", 1) + b"\x00"  # frame_id "" (+ NUL)
    body += b"\x00" * (-len(body) % 4)
    body += struct.pack("<I", fid) + bytes([0, 0, 0, len(data)]) + data.ljust(8, b"\x00")
    return b"\x00\x01\x00\x00" + body


def test_the_carrier_holds_exactly_the_protocol_bytes():
    bus = LocalBus()
    wire: list[bytes] = []
    bus.transport().subscribe("scout/can0/to_can_bus", lambda k, p, t: wire.append(p))
    node = ScoutBaseNode(interface="can_msgs", channel="can0")
    rt = NodeRuntime(node, bus.transport(), lockstep=False)
    put_cmd = bus.transport().declare_publisher("scout/cmd_vel", QOS["command"], False)
    put_fb = bus.transport().declare_publisher("scout/can0/from_can_bus", QOS["command"], False)
    rt.poll_realtime(1.0)  # start: 0x421; no cmd_vel yet, so no motion frame
    put_fb(msgs.serialize(frame_to_msg(P.system_state(0, CONTROL_MODE_CAN, 26.4), 1.01)), 0)
    put_cmd(msgs.serialize(msgs.twist(0.3, -0.5)), 0)
    rt.poll_realtime(1.02)
    rt.shutdown()  # the zero frame of the exit path
    assert wire[0] == _cdr_frame(1, 0, 0x421, bytes([1, 0, 0, 0, 0, 0, 0, 0]))
    # 0.3 m/s = 300 mm/s = 0x012C, -0.5 rad/s = -500 mrad/s = 0xFE0C, big-endian as on the wire
    assert wire[1] == _cdr_frame(1, 20_000_000, 0x111, bytes([0x01, 0x2C, 0xFE, 0x0C, 0, 0, 0, 0]))
    assert wire[1][-8:] == bytes(P.motion_command(0.3, -0.5).data)
    assert wire[2] == _cdr_frame(1, 20_000_000, 0x111, bytes(8)) and len(wire) == 3


def test_frame_conversion_round_trips_every_field():
    for frame in (
        P.odometry(-123456, 2**31 - 1),
        can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True),
        can.Message(arbitration_id=0x7FF, data=b"", is_remote_frame=True, dlc=0, is_extended_id=False),
    ):
        back = msg_to_frame(msgs.decode(msgs.serialize(frame_to_msg(frame, 3.25)), msgs.CAN_FRAME))
        assert back.arbitration_id == frame.arbitration_id and bytes(back.data) == bytes(frame.data)
        assert back.is_extended_id == frame.is_extended_id and back.is_remote_frame == frame.is_remote_frame
        assert back.dlc == frame.dlc and back.timestamp == 3.25
    bad = frame_to_msg(P.motion_command(0.1, 0.0), 0.0)
    bad.id = 0x800  # not an 11-bit id
    with pytest.raises(msgs.MessageError, match="11-bit"):
        msgs.decode(msgs.serialize(bad), msgs.CAN_FRAME)
    # ros2_socketcan's own names (its nodes without a namespace), and an absolute channel
    assert carrier_topics("/") == ("/to_can_bus", "/from_can_bus")
    assert carrier_topics("/can0", "device") == ("/can0/from_can_bus", "/can0/to_can_bus")
    assert carrier_topics("can0") == ("can0/to_can_bus", "can0/from_can_bus")
    for bad in ("", "can 0", "can0/", "//can0"):
        with pytest.raises(ValueError, match="carrier channel"):
            carrier_topics(bad)


class _Drive:
    """Base node + simulated firmware on one simulated clock, either on a virtual bus or on the carrier."""

    def __init__(self, carrier: bool, channel: str = "can0"):
        self.bus = LocalBus()
        self.nodes: list[NodeRuntime] = []
        if carrier:
            base = ScoutBaseNode(interface="can_msgs", channel=channel)
            self.firmware_node = FakeScoutNode(channel)
            self.nodes.append(NodeRuntime(self.firmware_node, self.bus.transport(), lockstep=False))
            self.fake = None
        else:
            channel = f"hil-test-{uuid.uuid4().hex}"
            base = ScoutBaseNode(interface="virtual", channel=channel)
            self.fake = FakeScout(channel)
        self.base_rt = NodeRuntime(base, self.bus.transport(), lockstep=False)
        self.put_cmd = self.bus.transport().declare_publisher("scout/cmd_vel", QOS["command"], False)
        self.odom: list[tuple[float, ...]] = []
        self.bus.transport().subscribe(
            "scout/odom",
            lambda k, p, t: self.odom.append(msgs.odometry_to_tuple(msgs.decode(p, msgs.ODOMETRY))),
        )

    def firmware(self) -> FakeScout:
        return self.fake if self.fake is not None else self.firmware_node.fake

    def run(self, seconds: float, cmd: tuple[float, float]) -> None:
        for k in range(round(seconds / DT)):
            t = k * DT
            if k % 4 == 0:
                self.put_cmd(msgs.serialize(msgs.twist(*cmd)), 0)
            self.base_rt.poll_realtime(t)
            if self.fake is not None:
                self.fake.poll(t)
            for rt in self.nodes:
                rt.poll_realtime(t)

    def close(self) -> None:
        self.base_rt.shutdown()
        for rt in self.nodes:
            rt.shutdown()
        if self.fake is not None:
            self.fake.close()


def test_base_node_drives_the_same_on_the_carrier_as_on_a_virtual_bus():
    runs = {}
    for carrier, channel in ((False, ""), (True, "can0"), (True, "/")):  # "/": ros2_socketcan's names
        d = _Drive(carrier, channel) if carrier else _Drive(carrier)
        try:
            d.run(2.0, (0.4, 0.6))
            fw = d.firmware()
            runs[channel] = (d.odom, fw.commands_received, fw.control_mode, fw.x, fw.y, fw.yaw)
        finally:
            d.close()
    virtual, carried = runs[""], runs["can0"]
    assert carried[2] == CONTROL_MODE_CAN and carried[1] > 80  # 50 Hz commands reached the firmware
    assert abs(carried[3]) > 0.5 and abs(carried[5]) > 0.5  # it drove and turned
    # The carrier delivers within the same poll, the virtual bus too: identical to the last bit.
    assert carried == virtual and runs["/"] == virtual


def test_firmware_feedback_rates_and_system_state_count():
    fw = ScoutFirmware(periods_s={"system_state": 0.02, "motion_state": 0.02, "odometry": 0.04})
    got = [(round(k * 0.01, 2), fw.feedback(k * 0.01, 0.0, 0.0, 0.0, 0.0)) for k in range(9)]
    ids = {t: [f.arbitration_id for f in frames] for t, frames in got}
    assert ids[0.0] == [0x211, 0x221, 0x311] and ids[0.01] == [] and ids[0.02] == [0x211, 0x221]
    assert ids[0.04] == [0x211, 0x221, 0x311] and ids[0.08] == [0x211, 0x221, 0x311]
    counts = [P.decode(f).count for _, frames in got for f in frames if f.arbitration_id == 0x211]
    assert counts == [0, 1, 2, 3, 4]
    fw.count = 255
    assert P.decode(fw.feedback(1.0, 0, 0, 0, 0)[0]).count == 255 and fw.count == 0


# --- the world's virtual SCOUT in lockstep -------------------------------------------------------


class _CmdSource(Node):
    """Stands in for the controller: a constant cmd_vel every 40 ms from ``t_on`` on."""

    name = "controller"
    period_s = 0.04
    outputs = [Output("cmd_vel", msgs.TWIST, qos="command")]

    def __init__(self, t_on: float = 0.1):
        self.t_on = t_on

    def step(self, io: NodeIO) -> None:
        if io.now >= self.t_on - 1e-9:
            io.publish("cmd_vel", msgs.twist(0.2, 0.0))


class _Sniffer(Node):
    name = "sniffer"
    inputs = [
        Input("can0/from_can_bus", msgs.CAN_FRAME, queue_size=512),
        Input("can0/to_can_bus", msgs.CAN_FRAME, queue_size=512),
        Input("odom", msgs.ODOMETRY, queue_size=512),
    ]

    def __init__(self):
        self.log: list[tuple[int, str, float, object]] = []

    def step(self, io: NodeIO) -> None:
        for topic in ("can0/from_can_bus", "can0/to_can_bus"):
            for m in io.take(topic):
                self.log.append((io.tick, topic, msgs.stamp_s(m.header), P.decode(msg_to_frame(m))))
        for m in io.take("odom"):
            self.log.append((io.tick, "odom", msgs.stamp_s(m.header), msgs.odometry_to_tuple(m)[0]))


def _lockstep(ticks: int):
    from cosim.run.graph import sim_base_params
    from cosim.sim.world_process import EpisodeSpec, WorldNode
    from runtime.clock import LocalBarrier, LockstepMaster

    spec = EpisodeSpec(
        index=0,
        seed=3,
        scene="empty",
        randomize={"textures": False, "lighting": False, "clutter": 0},
        start={"distance_m": [2.0, 2.0], "bearing_deg": [0, 0], "heading_deg": [0, 0]},
        timeout_s=60.0,
    )
    world = WorldNode([spec], base="can")
    bus = LocalBus()
    sniffer = _Sniffer()
    base = ScoutBaseNode(**sim_base_params())
    parts = [NodeRuntime(n, bus.transport()) for n in (base, _CmdSource(), sniffer)]
    master = LockstepMaster(NodeRuntime(world, bus.transport()), LocalBarrier(parts), 0.02)
    for _ in range(ticks):
        master.step()
    for rt in parts:
        rt.shutdown()
    return world, base, sniffer.log


def test_world_virtual_scout_maps_frames_onto_ticks():
    world, base, log = _lockstep(60)
    feedback = [(tick, stamp, item) for tick, topic, stamp, item in log if topic == "can0/from_can_bus"]
    host = [(tick, stamp, item) for tick, topic, stamp, item in log if topic == "can0/to_can_bus"]
    # One 0x211, 0x221 and 0x311 per 20 ms tick, stamped with the tick they describe, seen that tick.
    per_tick: dict[int, list] = {}
    for tick, stamp, item in feedback:
        assert stamp == pytest.approx(tick * 0.02, abs=1e-9)
        per_tick.setdefault(tick, []).append(type(item))
    kinds = [SystemState, type(P.decode(P.motion_state(0, 0))), WheelOdometry]
    # ... and the BMS summary (0x361) every fifth tick (the profile's 0.1 s), last.
    bms_every = round(world.virtual_base.firmware.periods_s["bms_basic"] / 0.02)
    assert bms_every == 5
    with_bms = [*kinds, BmsBasic]
    assert all(v == (with_bms if tick % bms_every == 0 else kinds) for tick, v in per_tick.items())
    assert sorted(per_tick) == list(range(60))
    counts = [item.count for _, _, item in feedback if isinstance(item, SystemState)]
    assert counts == list(range(60))
    # The CAN-mode request goes out first (base's tick 0), and the world obeys it from tick 1 on.
    assert host[0][2].__class__.__name__ == "ControlModeConfig" and host[0][0] == 1
    modes = [item.control_mode for tick, _, item in feedback if isinstance(item, SystemState)]
    assert modes[0] != CONTROL_MODE_CAN and set(modes[2:]) == {CONTROL_MODE_CAN}
    # The first non-zero command: published by the base at tick k (stamp k*dt), visible at k+1.
    first = next((t, s, m) for t, s, m in host if isinstance(m, MotionCommand) and m.linear_mps > 0)
    assert first[2] == MotionCommand(0.2, 0.0)
    assert first[0] == round(first[1] / 0.02) + 1
    # The stand-in controller first publishes at 0.12 s (its 40 ms grid from t_on = 0.1 s), tagged for
    # tick 7: the base's first live frame is stamped 0.14 s, and the world obeys it at tick 8.
    assert first[1] == pytest.approx(0.14, abs=1e-9) and first[0] == 8
    # The body moved, and the base node's odometry (from 0x311) agrees with the encoders.
    odom_x = [x for _, topic, _, x in log if topic == "odom"]
    left, right = world.world.wheel_travel()
    assert odom_x[-1] == pytest.approx((left + right) / 2, abs=0.01) and odom_x[-1] > 0.05
    assert base.decode_errors == 0 and base.send_errors == 0


def test_world_virtual_scout_run_is_a_function_of_the_ticks():
    a, b = _lockstep(40)[2], _lockstep(40)[2]
    assert a == b and len(a) > 100


def test_cosim_run_refuses_faults_the_can_base_cannot_carry(tmp_path, capsys):
    from cosim.cli import main

    path = tmp_path / "drift.yaml"
    path.write_text(
        "name: drift\nepisodes: 1\nworld: {scene: bedroom}\npolicy: expert\n"
        "faults:\n  - {at_s: 0, pose_drift: {x_m: -0.05}}\n"
    )
    assert main(["run", str(path), "--base", "can", "--no-record", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "--base can" in err and "faults[0] (pose_drift)" in err and str(path) in err
