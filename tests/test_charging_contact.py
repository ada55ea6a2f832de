"""The charging contact from the base: the BMS frame's bytes, the three sources, silence, and a
``--base can`` episode that ends ``docked`` only through the base node's contact signal."""

from __future__ import annotations

import math
import uuid

import can
import pytest
from short_scenarios import short_expert

from bridge import messages as msgs
from bridge.hardware.charging import ChargingConfig
from bridge.hardware.fake_scout import FakeScout
from bridge.hardware.scout_can import BmsBasic, ProtocolError, ScoutBaseNode, ScoutCanProtocol
from bridge.node import NodeRuntime
from bridge.transport import LocalBus

P = ScoutCanProtocol()
DT = 0.01


def test_bms_basic_frame_bytes_both_ways():
    # SOC 80 %, SOH 100 %, 26.4 V = 264 = 0x0108, -0.8 A = -8 = 0xFFF8, 25.0 degC = 250 = 0x00FA
    m = P.bms_basic(80, 100, 26.4, -0.8, 25.0)
    assert m.arbitration_id == 0x361 and not m.is_extended_id
    assert bytes(m.data) == bytes([80, 100, 0x01, 0x08, 0xFF, 0xF8, 0x00, 0xFA])
    got = P.decode(m)
    assert isinstance(got, BmsBasic) and (got.soc_pct, got.soh_pct) == (80, 100)
    assert (got.voltage_v, got.current_a, got.temperature_c) == pytest.approx((26.4, -0.8, 25.0))
    with pytest.raises(ProtocolError, match="0x361"):
        P.decode(can.Message(arbitration_id=0x361, data=bytes(5), is_extended_id=False))


@pytest.mark.parametrize(
    "bad, named",
    [
        ({"source": "gpio"}, "charging.source"),
        ({"charging_current_sign": 0}, "charging_current_sign"),
        ({"min_current_a": math.nan}, "min_current_a"),
        ({"timeout_s": 0}, "timeout_s"),
        ({"source": "can_input"}, "input_id"),
        ({"source": "can_input", "input_id": 0x5A0, "input_byte": 8}, "input_byte"),
        ({"source": "can_input", "input_id": 0x5A0, "input_mask": 0}, "input_mask"),
        ({"min_current": 1.0}, "unknown key(s) min_current"),
    ],
)
def test_a_bad_charging_setting_is_refused_naming_the_key(bad, named):
    with pytest.raises(ValueError, match=named.replace("(", r"\(").replace(")", r"\)")):
        ChargingConfig.from_dict(bad)
    with pytest.raises(ValueError, match="charging"):
        ScoutBaseNode(interface="virtual", channel="unused", charging=bad)


class ContactRig:
    """The base node and the simulated firmware on one virtual channel, on one simulated clock."""

    def __init__(self, **node_kwargs):
        self.channel = f"contact-{uuid.uuid4().hex}"
        self.fake = FakeScout(self.channel)
        self.other = can.Bus(interface="virtual", channel=self.channel)  # an owner's contact input
        self.node = ScoutBaseNode(interface="virtual", channel=self.channel, **node_kwargs)
        self.bus = LocalBus()
        self.rt = NodeRuntime(self.node, self.bus.transport(), lockstep=False)
        self.battery: list[tuple[float, bool, float]] = []
        self.bus.transport().subscribe("scout/battery_state", self._on_battery)
        self.t = 0.0

    def _on_battery(self, key: str, payload: bytes, tag: int) -> None:
        m = msgs.decode(payload, msgs.BATTERY_STATE)
        charging = m.power_supply_status == msgs.POWER_SUPPLY_STATUS_CHARGING
        self.battery.append((msgs.stamp_s(m.header), charging, float(m.current)))

    def run_for(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.rt.poll_realtime(self.t)
            self.fake.poll(self.t)
            self.t = round(self.t + DT, 9)

    def since(self, t0: float) -> list[bool]:
        return [c for t, c, _ in self.battery if t >= t0 - 1e-9]

    def close(self) -> None:
        self.rt.shutdown()
        self.fake.close()
        self.other.shutdown()


@pytest.fixture
def rig_factory():
    rigs: list[ContactRig] = []

    def make(**kw) -> ContactRig:
        rigs.append(ContactRig(**kw))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def test_the_bms_current_says_when_the_dock_conducts(rig_factory):
    rig = rig_factory()
    rig.run_for(0.5)
    assert rig.battery and not any(rig.since(0.0))  # discharging: the robot's own load
    assert rig.battery[-1][2] == pytest.approx(-0.8)  # the BMS current is carried over
    rig.fake.charging = True
    t_on = rig.t
    rig.run_for(0.5)
    flags = rig.since(t_on)
    # The first BMS frame after the plates touch says charging, and every one after it; the node
    # reads it within one BMS period and one node step.
    period = rig.fake.periods_s["bms_basic"]
    assert flags[-1] and flags == sorted(flags) and sum(flags) >= len(flags) - 1
    assert [t for t, c, _ in rig.battery if c][0] - t_on <= period + 0.02 + 1e-9
    state = rig.node.contact.current(rig.t)
    assert state is not None and state.charging and state.soc_pct == 80


def test_the_sign_of_a_charging_current_is_the_profiles(rig_factory):
    """The same charger current, read with the opposite sign convention, is no contact."""
    rig = rig_factory(charging={"charging_current_sign": -1})
    rig.fake.charging = True
    rig.run_for(0.5)
    assert rig.battery and not any(rig.since(0.0))


def test_a_silent_bms_stops_the_contact_report(rig_factory):
    """A dead BMS is never read as a charger that stays connected: nothing is published."""
    rig = rig_factory(charging={"timeout_s": 0.3})
    rig.fake.charging = True
    rig.run_for(0.5)
    assert rig.battery[-1][1] is True
    period = rig.fake.periods_s.pop("bms_basic")  # the BMS frame stops; the rest of the feedback goes on
    n, t_off = len(rig.battery), rig.t
    rig.run_for(1.0)
    assert len(rig.battery) == n and rig.node.contact.current(rig.t) is None
    last = rig.node.contact.reading  # the last BMS reading: fresh for exactly timeout_s
    assert last is not None and t_off - period - 0.03 <= last.t_s <= t_off
    assert rig.node.contact.current(last.t_s + 0.29) is last
    assert rig.node.contact.current(last.t_s + 0.31) is None


def test_an_owners_contact_frame_on_the_bus_is_a_source(rig_factory):
    rig = rig_factory(
        charging={"source": "can_input", "input_id": 0x5A0, "input_byte": 1, "input_mask": 0x04}
    )
    rig.fake.charging = True  # the BMS says charging, but this source is not the BMS
    rig.run_for(0.3)
    assert rig.battery == []
    rig.other.send(can.Message(arbitration_id=0x5A0, data=bytes([0xFF, 0x04]), is_extended_id=False))
    rig.run_for(0.05)
    rig.other.send(can.Message(arbitration_id=0x5A0, data=bytes([0xFF, 0xFB]), is_extended_id=False))
    rig.run_for(0.05)
    assert [c for _, c, _ in rig.battery] == [True, False]


# --- a --base can episode in lockstep --------------------------------------------------------------

SCENARIO = short_expert("can-contact", timeout_s=60)


def _can_episode(tmp_path, monkeypatch, charging: dict | None):
    from cosim.run import graph
    from cosim.scenario import load_scenario

    if charging is not None:
        plain = graph.sim_base_params
        monkeypatch.setattr(
            graph, "sim_base_params", lambda *a, **k: {**plain(*a, **k), "charging": charging}
        )
        # One attempt: the typed failure ends the episode instead of two back-off retries.
        params = graph.GraphSpec.node_params

        def one_attempt(self):
            out = params(self)
            out["controller"]["docking"]["max_retries"] = 0
            return out

        monkeypatch.setattr(graph.GraphSpec, "node_params", one_attempt)
    path = tmp_path / "can_contact.yaml"
    path.write_text(SCENARIO)
    bus = LocalBus()
    battery: list[bool] = []

    def tap(key: str, payload: bytes, tag: int) -> None:
        if key == "scout/battery_state":
            m = msgs.decode(payload, msgs.BATTERY_STATE)
            battery.append(m.power_supply_status == msgs.POWER_SUPPLY_STATUS_CHARGING)

    bus.tap.append(tap)
    res = graph.run_in_process(load_scenario(path), bus=bus, base="can", with_camera=False)
    return res[0], battery


@pytest.mark.integration
def test_a_can_base_episode_docks_on_the_base_nodes_contact_signal(tmp_path, monkeypatch):
    """The world publishes no battery_state with the CAN base: the contact that ends the episode
    ``docked`` is the base node's, from the virtual SCOUT's BMS frame. Without a contact source the
    same episode reaches the dock but fails as no_contact."""
    res, battery = _can_episode(tmp_path, monkeypatch, None)
    assert res["success"] and res["dock_status"]["phase"] == "docked", res
    assert battery and battery[-1] and not battery[0]
    res, battery = _can_episode(tmp_path, monkeypatch, {"source": "none"})
    assert battery == []
    assert not res["success"] and res["dock_status"]["phase"] == "failed", res["dock_status"]
    assert res["dock_status"]["result_code"] == "no_contact", res["dock_status"]
    assert res["final_position_error_m"] < 0.05  # it reached the docked pose, and said it had no signal
