"""Minimal example nodes: the smallest complete users of the node runtime.

They are used by the transport tests and benchmarks and are a template for new nodes:
``DemoSource`` plays the master's part (publishes the clock and a counter every tick);
``DemoRelay`` reads what others published, mixes in its own seeded random numbers and
republishes, so any difference in what a node saw at a tick shows up in the message log.
"""

from __future__ import annotations

import hashlib
import json
from typing import ClassVar

from bridge import messages as msgs
from bridge.node import Input, Node, NodeIO, Output


def _digest(text: str) -> str:
    return hashlib.sha1(text.encode()).hexdigest()[:8]


class DemoSource(Node):
    name = "source"
    period_s = 0.0
    outputs: ClassVar[list[Output]] = [Output("/sim/clock", msgs.CLOCK), Output("demo/source", msgs.STRING)]
    inputs: ClassVar[list[Input]] = [Input("demo/relay_a", msgs.STRING), Input("demo/relay_b", msgs.STRING)]

    def step(self, io: NodeIO) -> None:
        seen = [m.data for m in io.take("demo/relay_a") + io.take("demo/relay_b")]
        io.publish("/sim/clock", msgs.clock(io.now))
        io.publish("demo/source", msgs.string(f"{io.tick}:{_digest('|'.join(seen))}"))


class DemoRelay(Node):
    """Relays with a twist; ``name`` is set per instance so two relays can run."""

    name = "relay"
    period_s = 0.02
    inputs: ClassVar[list[Input]] = [
        Input("demo/source", msgs.STRING),
        Input("demo/relay_a", msgs.STRING),
        Input("demo/relay_b", msgs.STRING),
    ]
    outputs: ClassVar[list[Output]] = [
        Output("demo/relay_a", msgs.STRING),
        Output("demo/relay_b", msgs.STRING),
    ]

    def __init__(self, name: str = "relay_a", period_s: float = 0.02):
        if name not in ("relay_a", "relay_b"):
            raise ValueError(f"DemoRelay name must be relay_a or relay_b, got {name!r}")
        self.name = name  # type: ignore[misc]
        self.period_s = period_s
        self.other = "demo/relay_b" if name == "relay_a" else "demo/relay_a"

    def step(self, io: NodeIO) -> None:
        src = [m.data for m in io.take("demo/source")]
        other = [m.data for m in io.take(self.other)]
        io.take(f"demo/{self.name}")
        noise = int(io.rng.integers(0, 1_000_000))
        io.publish(f"demo/{self.name}", msgs.string(f"{io.tick}:{noise}:{_digest('|'.join(src + other))}"))


class DemoNoop(Node):
    """Does nothing but take part in the barrier (lockstep benchmark)."""

    name = "noop"
    period_s = 0.0

    def __init__(self, name: str = "noop"):
        self.name = name  # type: ignore[misc]

    def step(self, io: NodeIO) -> None:
        pass


# Every message type the echo node understands by default: short name -> ROS type.
ECHO_TYPES: dict[str, str] = {
    "image": msgs.IMAGE,
    "camera_info": msgs.CAMERA_INFO,
    "pointcloud": msgs.POINTCLOUD2,
    "imu": msgs.IMU,
    "odometry": msgs.ODOMETRY,
    "twist": msgs.TWIST,
    "pose_stamped": msgs.POSE_STAMPED,
    "path": msgs.PATH,
    "clock": msgs.CLOCK,
    "string": msgs.STRING,
    "tick": msgs.TICK,
    "tick_ack": msgs.TICK_ACK,
    "heartbeat": msgs.HEARTBEAT,
    "dock_command": msgs.DOCK_COMMAND,
    "dock_status": msgs.DOCK_STATUS,
    "sim_state": msgs.SIM_STATE,
    "ground_truth": msgs.GROUND_TRUTH,
    "episode_control": msgs.EPISODE_CONTROL,
    "event": msgs.EVENT,
}


class DemoEcho(Node):
    """Republishes every message it accepted on ``echo/in/<short>`` to ``echo/out/<short>``.

    It makes the receive path observable from outside the process: what the runtime's
    validation let through comes back re-serialized (byte-exact if CDR round-trips), and
    ``echo/stats`` carries the runtime's per-key counts as JSON
    ``{key: {"received": n, "rejected": {reason: n}}}`` whenever they change, so a test can
    send garbage to a real node process and read how it was judged.
    """

    name = "echo"
    period_s = 0.0

    def __init__(self, name: str = "echo", types: dict[str, str] | None = None):
        self.name = name  # type: ignore[misc]
        self.types = dict(ECHO_TYPES if types is None else types)
        self.inputs = [Input(f"echo/in/{n}", t, queue_size=256) for n, t in self.types.items()]  # type: ignore[misc]
        self.outputs = [Output(f"echo/out/{n}", t) for n, t in self.types.items()]  # type: ignore[misc]
        self.outputs.append(Output("echo/stats", msgs.STRING))
        self._last_stats = ""

    def step(self, io: NodeIO) -> None:
        for short in self.types:
            for msg in io.take(f"echo/in/{short}"):
                io.publish(f"echo/out/{short}", msg)
        # dict() copies in one C call, so a receive thread adding a key cannot break the loop.
        snapshot = {
            key: {"received": st.received, "rejected": dict(st.rejected)}
            for key, st in dict(io.stats()).items()
        }
        text = json.dumps(snapshot, sort_keys=True)
        if text != self._last_stats:
            self._last_stats = text
            io.publish("echo/stats", msgs.string(text))
