"""Lockstep determinism across three real processes and against the in-process bus."""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict

import pytest
import zenoh

from bridge.demo_nodes import DemoRelay, DemoSource
from bridge.node import NodeRuntime
from bridge.transport import LocalBus, zenoh_config
from runtime.clock import LocalBarrier, LockstepMaster
from runtime.launcher import Launcher, NodeSpec

pytestmark = pytest.mark.process

TICKS = 150


def run_three_processes(tmp_path, seed: int) -> dict[str, list[bytes]]:
    specs = [
        NodeSpec(name="relay_a", node="bridge.demo_nodes:DemoRelay", params={"name": "relay_a"}),
        NodeSpec(
            name="relay_b", node="bridge.demo_nodes:DemoRelay", params={"name": "relay_b", "period_s": 0.03}
        ),
    ]
    log: dict[str, list[bytes]] = defaultdict(list)
    lock = threading.Lock()
    report = tmp_path / f"master_{seed}.json"
    with Launcher(specs, seed=seed, echo_logs=False) as launcher:
        tap = zenoh.open(zenoh_config(mode="client", connect=[launcher.endpoint]))

        def on_sample(s):
            key = str(s.key_expr)
            if key.startswith(("scout/demo", "sim/clock")):
                with lock:
                    log[key].append(s.payload.to_bytes())

        sub = tap.declare_subscriber("**", on_sample)
        launcher.wait_alive(30)
        master_spec = NodeSpec(
            name="source",
            module="runtime.clock",
            args=[
                "--master",
                "bridge.demo_nodes:DemoSource",
                "--participants",
                "relay_a,relay_b",
                "--ticks",
                str(TICKS),
                "--dt",
                "0.01",
                "--report",
                str(report),
            ],
        )
        # The master joins the relays' router; its own launcher cleans it up on every exit path.
        with Launcher([master_spec], seed=seed, echo_logs=False, router=launcher.endpoint) as master:
            assert master.procs["source"].popen.wait(timeout=60) == 0
        # The tap is a passive observer: wait (bounded) until its last samples have landed.
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with lock:
                # relay_a steps every 2 ticks, relay_b every 3 (periods 0.02 / 0.03 s at dt 0.01 s)
                want = {
                    "sim/clock": TICKS,
                    "scout/demo/source": TICKS,
                    "scout/demo/relay_a": -(-TICKS // 2),
                    "scout/demo/relay_b": -(-TICKS // 3),
                }
                if all(len(log[k]) >= n for k, n in want.items()):
                    break
            time.sleep(0.01)
        sub.undeclare()
        tap.close()
    assert json.loads(report.read_text())["ticks"] == TICKS
    return dict(log)


def run_in_process(seed: int) -> dict[str, list[bytes]]:
    bus = LocalBus()
    log: dict[str, list[bytes]] = defaultdict(list)
    bus.tap.append(lambda key, payload, tag: log[key].append(payload))
    master = NodeRuntime(DemoSource(), bus.transport(), seed=seed)
    parts = [
        NodeRuntime(DemoRelay("relay_a"), bus.transport(), seed=seed),
        NodeRuntime(DemoRelay("relay_b", period_s=0.03), bus.transport(), seed=seed),
    ]
    lm = LockstepMaster(master, LocalBarrier(parts), dt=0.01)
    for _ in range(TICKS):
        lm.step()
    return dict(log)


def test_three_process_lockstep_is_deterministic_and_matches_in_process(tmp_path):
    first = run_three_processes(tmp_path, seed=3)
    second = run_three_processes(tmp_path, seed=3)
    local = run_in_process(seed=3)
    assert set(first) == {"sim/clock", "scout/demo/source", "scout/demo/relay_a", "scout/demo/relay_b"}
    assert len(first["sim/clock"]) == TICKS
    assert first == second
    assert first == local
    # The relays' outputs depend on what they saw, so a visibility slip would show here;
    # and the seed matters:
    assert run_in_process(seed=4)["scout/demo/relay_a"] != local["scout/demo/relay_a"]
