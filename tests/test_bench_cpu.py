"""The CPU accounting of ``cosim bench transport``: per-process CPU read from /proc is right."""

from __future__ import annotations

import subprocess
import sys

import pytest

from cosim.bench.transport import _cpu_split, _proc_cpu_s

BURN_S = 0.4

# Burns BURN_S of its own CPU, says so, then blocks (no CPU) until stdin closes.
BURNER = f"""
import sys, time
while time.process_time() < {BURN_S}:
    pass
print(time.process_time(), flush=True)
sys.stdin.read()
"""


@pytest.mark.process
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux only")
def test_proc_cpu_reads_what_a_process_burned_and_nothing_while_it_blocks():
    proc = subprocess.Popen(
        [sys.executable, "-c", BURNER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        own = float(proc.stdout.readline())  # the child's own process_time at the end of the burn
        first = _proc_cpu_s(proc.pid)
        second = _proc_cpu_s(proc.pid)
        assert first is not None and second is not None
        # /proc counts in clock ticks (10 ms) and also holds the interpreter's start-up; the
        # child's own count is the floor.
        assert own - 0.02 <= first <= own + 0.5
        assert second - first < 0.05  # blocked on stdin: no CPU
    finally:
        proc.stdin.close()
        proc.wait(timeout=10)
    assert _proc_cpu_s(proc.pid) is None  # gone: reported as unknown, not as zero


def test_cpu_split_sums_the_deltas_and_refuses_unknown_readings():
    split = _cpu_split(1.5, [1.0, 2.0], [1.25, 2.5], 0.75, "master", "participants")
    assert split == {"master": 1.5, "participants": 0.75, "participants_each": [0.25, 0.5], "router": 0.75}
    assert _cpu_split(1.5, [1.0, None], [1.25, 2.5], 0.75, "master", "participants") is None


def test_the_transport_benchmark_receiver_accepts_every_frame_it_is_sent():
    """The latency figures wait for one ack per frame: a frame the receiving runtime rejects (a
    stamp it takes for one from the future, a validation error) would stall the benchmark."""
    import numpy as np

    from bridge.messages import twist
    from bridge.node import NodeRuntime
    from bridge.transport import LocalBus
    from cosim.bench.transport import KINDS, LAYER_PREFIX, _BenchSource, _frame_pair, receiver_runtime

    bus = LocalBus()
    acks: list[tuple[int, int]] = []
    receiver = receiver_runtime(bus.transport(LAYER_PREFIX), lambda kind, count: acks.append((kind, count)))
    sender = NodeRuntime(_BenchSource(), bus.transport(LAYER_PREFIX), lockstep=True)
    rng = np.random.default_rng(0)
    for i in range(4):
        rgb, depth = _frame_pair(rng, float(i))
        sender.publish(receiver.node.inputs[0].name, rgb)
        sender.publish(receiver.node.inputs[1].name, depth)
    sender.publish(receiver.node.inputs[2].name, twist(0.1, 0.0))
    pair, twist = KINDS["layer_pair"], KINDS["layer_twist"]
    assert acks == [(pair, 1), (pair, 2), (pair, 3), (pair, 4), (twist, 1)]
    assert not any(stats.rejected for stats in receiver.stats.values())
