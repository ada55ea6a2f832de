"""The world as its own process over Zenoh: the SCOUT base watchdog stops a silent base.

The world runs in realtime mode; this test is the controller: it streams ``scout/cmd_vel``
over Zenoh, falls silent, and watches the wheel odometry the world publishes.
"""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from bridge import messages as msgs
from bridge.transport import zenoh_config
from robots.scout_mini import load_params
from runtime.launcher import Launcher, NodeSpec

pytestmark = pytest.mark.process

SCENARIO = """
name: watchdog
mode: realtime
seed: 3
world: {scene: bedroom, randomize: {textures: false, lighting: false, clutter: 0}}
robot: {start: {distance_m: [2.5, 2.5], bearing_deg: [0, 0], heading_deg: [180, 180]}}
pass: {timeout_s: 6}
"""


def test_base_watchdog_stops_the_robot_half_a_second_after_cmd_vel_falls_silent(tmp_path):
    scen = tmp_path / "watchdog.yaml"
    scen.write_text(SCENARIO)
    spec = NodeSpec(
        name="world",
        module="cosim.sim.world_process",
        args=["--scenario", str(scen), "--participants", "", "--results", str(tmp_path / "r.jsonl")],
    )
    odom: list[tuple[float, float]] = []
    clock = {"t": 0.0}
    lock = threading.Lock()
    with Launcher([spec], echo_logs=False) as launcher:
        tap = zenoh.open(zenoh_config(mode="client", connect=[launcher.endpoint]))

        def on_odom(s):
            m = msgs.decode(s.payload.to_bytes(), msgs.ODOMETRY)
            with lock:
                odom.append((msgs.stamp_s(m.header), m.twist.twist.linear.x))

        def on_clock(s):
            clock["t"] = msgs.stamp_s(msgs.decode(s.payload.to_bytes(), msgs.CLOCK).clock)

        subs = [tap.declare_subscriber("scout/odom", on_odom), tap.declare_subscriber("sim/clock", on_clock)]
        pub = tap.declare_publisher(
            "scout/cmd_vel", congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        deadline = time.monotonic() + 60
        while clock["t"] < 0.5 and time.monotonic() < deadline:  # world built and running
            time.sleep(0.02)
        assert clock["t"] >= 0.5, "world never started"
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            pub.put(msgs.serialize(msgs.twist(0.3, 0.0)))
            t_last = clock["t"]
            time.sleep(0.05)
        time.sleep(1.5)
        for s in subs:
            s.undeclare()
        tap.close()
    with lock:
        samples = list(odom)
    accel = load_params().motion_max_linear_accel_mps2

    def speed_at(t: float) -> float:
        return min(samples, key=lambda item: abs(item[0] - t))[1]

    assert speed_at(t_last) > 0.25  # it was driving at the commanded speed
    assert speed_at(t_last + 0.4) > 0.25  # still inside the 0.5 s timeout: keeps going
    stop_by = t_last + 0.5 + 0.3 / accel + 0.15  # timeout + ramp down at the accel limit + a tick
    assert abs(speed_at(stop_by)) < 0.02
    # It really was the watchdog: once commands stopped, the speed fell only after ~0.5 s.
    falling = [t for t, v in samples if t > t_last and v < 0.2]
    assert falling and falling[0] > t_last + 0.45
