"""Each example in examples/ runs and does what its docstring says."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bridge import messages as msgs

ROOT = Path(__file__).resolve().parents[1]


def test_the_one_fault_scenario_validates_with_its_fault():
    from cosim.scenario import load_scenario

    sc = load_scenario(ROOT / "examples" / "one_fault.yaml")
    assert [f.kind for f in sc.faults] == ["odometry"]
    assert sc.faults[0].params.wheel_scale_error_right == pytest.approx(0.03)


@pytest.mark.process
def test_a_policy_swapped_in_docks_on_the_example_scenario():
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    run = subprocess.run(
        [sys.executable, "-m", "examples.straight_policy"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "example_straight on one_fault.yaml: docked" in run.stdout


@pytest.mark.process
def test_the_custom_node_sums_the_distance_driven(zenoh_router):
    """The example node as its own process on a router: 1 m of odometry in 0.1 m steps -> 1 m."""
    endpoint, session = zenoh_router
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    node = subprocess.Popen(
        [sys.executable, "-m", "examples.distance_node", "--connect", endpoint, "--mode", "realtime"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    got: list[float] = []
    cond = threading.Condition()

    def on_distance(sample) -> None:
        with cond:
            got.append(float(msgs.deserialize(sample.payload.to_bytes(), msgs.STRING).data))
            cond.notify_all()

    sub = session.declare_subscriber("scout/example/distance", on_distance)
    odom = session.declare_publisher("scout/odom")

    def put(x: float) -> None:
        odom.put(msgs.serialize(msgs.odometry(time.time(), x, 0.0, 0.0, 0.0, 0.0), msgs.ODOMETRY))

    try:
        deadline = time.monotonic() + 60
        x = 0.0
        with cond:  # until the node is up: it answers the first step it sees
            while not got:
                assert node.poll() is None, node.communicate()[1][-2000:]
                assert time.monotonic() < deadline, "the node never published"
                x += 0.001
                put(x)
                cond.wait(0.1)
            time.sleep(0.3)  # the warm-up's last messages
            start = got[-1]
        for k in range(1, 11):
            put(x + 0.1 * k)
            time.sleep(0.02)
        with cond:
            assert cond.wait_for(lambda: abs(got[-1] - start - 1.0) < 1e-4, timeout=10), (start, got[-5:])
    finally:
        sub.undeclare()
        node.terminate()
        node.wait(timeout=20)
