"""Safety on the robot path: software e-stop, stamps from the future, a dead policy, contact-only docking.

Everything runs on simulated clocks (``poll_realtime(t)``, ``update(t)``): no sleeps, and each
bound (0.5 s to zero and a typed failure) is checked against the time the fault began.
"""

from __future__ import annotations

import math
import uuid

import numpy as np
import pytest

from bridge import messages as msgs
from bridge.hardware.fake_scout import FakeScout
from bridge.hardware.scout_can import MotionCommand, ScoutBaseNode, ScoutCanProtocol
from bridge.node import Input, Node, NodeIO, NodeRuntime
from bridge.transport import QOS, LocalBus
from policies.control.docking import DockingInputs, DockingParams, DockingStateMachine, Plan
from policies.expert.vpg import plan_vpg

P = ScoutCanProtocol()
DT = 0.01


class _Base:
    """ScoutBaseNode against the fake firmware on a virtual bus, publishers for cmd_vel and estop."""

    def __init__(self, **kw):
        self.channel = f"safety-{uuid.uuid4().hex}"
        import can

        self.sniffer = can.Bus(interface="virtual", channel=self.channel)
        self.fake = FakeScout(self.channel)
        self.node = ScoutBaseNode(interface="virtual", channel=self.channel, **kw)
        self.bus = LocalBus()
        self.rt = NodeRuntime(self.node, self.bus.transport(), lockstep=False)
        self.put_cmd = self.bus.transport().declare_publisher("scout/cmd_vel", QOS["command"], False)
        self.put_estop = self.bus.transport().declare_publisher("scout/estop", QOS["reliable"], False)
        self.states: list[dict] = []
        import json

        self.bus.transport().subscribe(
            "scout/base/state",
            lambda k, p, t: self.states.append(json.loads(msgs.decode(p, msgs.STRING).data)),
        )
        self.t, self.k = 0.0, 0
        self.frames: list[tuple[float, MotionCommand]] = []

    def run_until(self, t_end: float, cmd: tuple[float, float] | None) -> None:
        while self.t < t_end - 1e-9:
            if cmd is not None and self.k % 4 == 0:
                self.put_cmd(msgs.serialize(msgs.twist(*cmd)), 0)
            self.rt.poll_realtime(self.t)
            self.fake.poll(self.t)
            while (f := self.sniffer.recv(timeout=0.0)) is not None:
                if f.arbitration_id == 0x111:
                    self.frames.append((self.t, P.decode(f)))
            self.k += 1
            self.t = self.k * DT

    def estop(self, on: bool) -> None:
        self.put_estop(msgs.serialize(msgs.boolean(on)), 0)

    def close(self) -> None:
        self.rt.shutdown()
        self.fake.close()
        self.sniffer.shutdown()


def test_software_estop_latches_zero_until_released_then_holds():
    b = _Base(estop_release_hold_s=0.5)
    try:
        b.run_until(0.5, cmd=(0.3, 0.0))
        assert b.frames[-1][1] == MotionCommand(0.3, 0.0)
        t_press = b.t
        b.estop(True)
        b.run_until(1.5, cmd=(0.3, 0.0))  # the controller keeps commanding: ignored
        b.run_until(2.5, cmd=None)  # nobody says anything more: it stays latched, zero every step
        latched = [(t, m) for t, m in b.frames if t > t_press + 0.02]
        assert latched and all(m == MotionCommand(0.0, 0.0) for _, m in latched)
        assert len([t for t, _ in latched if t > 1.5]) == pytest.approx(1.0 / 0.02, abs=1)  # not silence
        assert b.fake.v == 0.0 and any(s["estop"] and s["reason"] == "software e-stop" for s in b.states)
        t_release = b.t
        b.estop(False)
        b.run_until(4.0, cmd=(0.3, 0.0))
        after = [(t, m) for t, m in b.frames if t > t_release]
        moving = [t for t, m in after if m.linear_mps > 0]
        assert moving and min(moving) >= t_release + 0.5 - 1e-9  # the hold after release
        assert all(m == MotionCommand(0.0, 0.0) for t, m in after if t < t_release + 0.5 - 0.03)
    finally:
        b.close()


def test_stale_cmd_vel_is_reported_at_once_as_a_typed_state():
    b = _Base(cmd_timeout_s=0.25)
    try:
        b.run_until(1.0, cmd=(0.3, 0.0))
        t_last = b.t - DT - ((b.k - 1) % 4) * DT
        b.run_until(1.6, cmd=None)
        stale = [s for s in b.states if s["reason"] == "cmd_vel stale"]
        assert len(stale) == 1 and stale[0]["mode"] == "stopping"
        assert stale[0]["t"] <= t_last + 0.25 + 0.02 + 1e-9  # zero and the report within 0.27 s
    finally:
        b.close()


class _OdomSink(Node):
    name = "sink"
    inputs = [Input("odom", msgs.ODOMETRY, queue_size=16)]

    def __init__(self):
        self.seen: list[float] = []

    def step(self, io: NodeIO) -> None:
        self.seen += [msgs.stamp_s(m.header) for m in io.take("odom")]


def test_stamps_from_the_future_are_rejected_counted_in_realtime_only():
    bus = LocalBus()
    sink = _OdomSink()
    rt = NodeRuntime(sink, bus.transport(), lockstep=False, future_tolerance_s=0.25)
    put = bus.transport().declare_publisher("scout/odom", QOS["reliable"], False)
    for stamp in (99.9, 100.2, 101.0, 100.0):  # now = 100: the 1 s-ahead one is refused
        put(msgs.serialize(msgs.odometry(stamp, 0, 0, 0, 0, 0)), 0)
    rt.poll_realtime(100.0)
    assert sink.seen == [99.9, 100.2, 100.0]
    assert rt.stats["scout/odom"].rejected["stamp from the future"] == 1
    # In lockstep the world stamps the state after its physics step, a tick ahead: never refused.
    lock = NodeRuntime(_OdomSink(), bus.transport(), lockstep=True)
    put(msgs.serialize(msgs.odometry(101.0, 0, 0, 0, 0, 0)), 1)
    lock.handle_tick(1, 100.0, {}, 2)
    assert lock.node.seen == [101.0] and not lock.stats["scout/odom"].rejected


# --- the docking state machine -----------------------------------------------------------------


def _approach(params: DockingParams):
    """A state machine driving a perfect unicycle from 1.5 m in front of the dock at (0, 0)."""
    sm = DockingStateMachine(params)
    pose = [1.5, 0.0, math.pi]
    xy, yaw = plan_vpg(tuple(pose), (0.0, 0.0, 0.0), 0.35)
    sm.update(
        0.0, DockingInputs(pose=tuple(pose), velocity=(0.0, 0.0), obstacles_xy=np.zeros((0, 2)), start=True)
    )
    plan = Plan(xy, yaw, tuple(pose), 1)
    return sm, pose, plan


def _drive(sm, pose, t0, t1, first_plan=None, **inputs):
    t, cmd, st = t0, (0.0, 0.0), None
    plan = first_plan
    while t < t1 - 1e-9:
        inp = DockingInputs(
            pose=tuple(pose), velocity=cmd, obstacles_xy=np.zeros((0, 2)), plan=plan, **inputs
        )
        plan = None
        cmd, st = sm.update(t, inp)
        pose[0] += cmd[0] * math.cos(pose[2]) * 0.04
        pose[1] += cmd[0] * math.sin(pose[2]) * 0.04
        pose[2] += cmd[1] * 0.04
        t += 0.04
        if st.phase in ("docked", "failed"):
            break
    return t, cmd, st


def test_a_silent_policy_mid_approach_stops_the_robot_with_a_typed_failure():
    sm, pose, plan = _approach(DockingParams())
    t, cmd, st = _drive(sm, pose, 0.0, 1.0, first_plan=plan, policy_alive=True)
    assert st.phase in ("approach", "final_alignment") and cmd != (0.0, 0.0)
    cmd, st = sm.update(
        t, DockingInputs(pose=tuple(pose), velocity=cmd, obstacles_xy=np.zeros((0, 2)), policy_alive=False)
    )
    assert cmd == (0.0, 0.0) and st.phase == "failed" and st.failure == "policy_lost"
    assert st.nav2_error_code == 904 and st.retries == 0  # not retried: a dead policy cannot re-plan


def test_without_a_contact_signal_the_robot_path_never_reports_docked():
    # Simulation's default: no battery_state at all counts as docked at the goal (nothing to wait for).
    sm, pose, plan = _approach(DockingParams())
    _, _, st = _drive(sm, pose, 0.0, 60.0, first_plan=plan)
    assert st.phase == "docked"
    # The robot's launch file requires contact: the same blind arrival ends as no_contact.
    sm, pose, plan = _approach(DockingParams(require_contact=True, max_retries=0))
    _, cmd, st = _drive(sm, pose, 0.0, 60.0, first_plan=plan)
    assert st.phase == "failed" and st.failure == "no_contact" and cmd == (0.0, 0.0)
    # ... and with the charger's signal it docks.
    sm, pose, plan = _approach(DockingParams(require_contact=True))
    _, _, st = _drive(sm, pose, 0.0, 60.0, first_plan=plan, contact=True)
    assert st.phase == "docked"


def test_controller_node_stops_within_half_a_second_of_the_policy_going_silent():
    from policies.nodes import ControllerNode

    bus = LocalBus()
    ctrl = ControllerNode(policy_timeout_s=0.4)
    rt = NodeRuntime(ctrl, bus.transport(), lockstep=False)
    tr = bus.transport()
    pub = {
        k: tr.declare_publisher(f"scout/{k}", QOS["reliable"], False)
        for k in (
            "odom",
            "livox/imu",
            "livox/lidar",
            "dock/start",
            "dock/plan",
            "dock/policy_event",
            "battery_state",
        )
    }
    out: list[tuple[str, object]] = []
    tr.subscribe("scout/cmd_vel", lambda k, p, t: out.append(("cmd", msgs.decode(p, msgs.TWIST))))
    tr.subscribe(
        "scout/dock/status", lambda k, p, t: out.append(("status", msgs.decode(p, msgs.DOCK_STATUS)))
    )
    xy, yaw = plan_vpg((0.0, 0.0, 0.0), (1.5, 0.0, math.pi), 0.35)
    t_silent = 2.0
    for k in range(300):  # 10 ms steps, 3 s
        t = k * DT
        pub["odom"](msgs.serialize(msgs.odometry(t, 0, 0, 0, 0, 0)), 0)
        pub["livox/imu"](msgs.serialize(msgs.imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))), 0)
        if k % 10 == 0:
            pub["livox/lidar"](msgs.serialize(msgs.pointcloud_from_array(np.zeros((0, 4), np.float32), t)), 0)
            pub["battery_state"](msgs.serialize(msgs.battery_state(t, False)), 0)
            if t < t_silent - 1e-9:
                pub["dock/policy_event"](msgs.serialize(msgs.string('{"alive": true}')), 0)
        if k == 5:
            pub["dock/start"](
                msgs.serialize(msgs.make(msgs.DOCK_COMMAND, header=t, command="start", request_id=1)), 0
            )
        if k == 10:
            pub["dock/plan"](msgs.serialize(msgs.path_from_arrays(t, xy, yaw)), 0)
        rt.poll_realtime(t)
    cmds = [(m, s) for m, s in zip(out[0::2], out[1::2], strict=True)]
    times = [msgs.stamp_s(s[1].header) for _, s in cmds]
    moving = [t for (c, _), t in zip(cmds, times, strict=True) if c[1].linear.x != 0 or c[1].angular.z != 0]
    assert moving and max(moving) < t_silent + 0.5  # it was driving, and stopped
    failed = [t for (_, s), t in zip(cmds, times, strict=True) if s[1].phase == "failed"]
    assert failed and t_silent - 0.1 + 0.4 <= failed[0] <= t_silent + 0.5  # last heartbeat at 1.9 s
    assert cmds[-1][1][1].result_code == "policy_lost"
    assert all(
        c[1].linear.x == 0 and c[1].angular.z == 0
        for (c, _), t in zip(cmds, times, strict=True)
        if t >= failed[0]
    )
    rt.shutdown()


def test_controller_node_watches_the_policy_heartbeat():
    from policies.nodes import ControllerNode, PolicyNode

    assert ControllerNode().policy_timeout_s is None  # simulation: not watched unless configured
    with pytest.raises(ValueError, match="policy_timeout_s"):
        ControllerNode(policy_timeout_s=0.0)
    with pytest.raises(ValueError, match="heartbeat_period_s"):
        PolicyNode(policy="marker", heartbeat_period_s=-1.0)
