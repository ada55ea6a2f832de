"""Minimal example nodes: the smallest complete users of the node runtime.

They are used by the transport tests and benchmarks and are a template for new nodes:
``DemoSource`` plays the master's part (publishes the clock and a counter every tick);
``DemoRelay`` reads what others published, mixes in its own seeded random numbers and
republishes, so any difference in what a node saw at a tick shows up in the message log.
"""

from __future__ import annotations

import hashlib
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
    outputs: ClassVar[list[Output]] = [Output("demo/relay_a", msgs.STRING), Output("demo/relay_b", msgs.STRING)]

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
