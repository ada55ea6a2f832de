"""A custom node on the bus: how far the robot has driven, from its wheel odometry.

Run it beside any run or robot (it joins the Zenoh router given with --connect):

    python -m examples.distance_node --connect tcp/127.0.0.1:7447 --mode realtime

It subscribes to ``scout/odom`` (nav_msgs/Odometry, the base's wheel odometry) and publishes the
distance driven so far on ``scout/example/distance`` (std_msgs/String, metres as text) whenever it
grew. A node declares its topics; the runtime (``bridge.process``) opens the Zenoh session,
decodes and validates what arrives, and steps the node on its period.
"""

from __future__ import annotations

import math
import sys
from typing import ClassVar

from bridge import messages as msgs
from bridge.node import Input, Node, NodeIO, Output


class DistanceNode(Node):
    """Sums the planar distance between successive odometry poses."""

    name = "distance"
    period_s = 0.05
    inputs: ClassVar[list[Input]] = [Input("odom", msgs.ODOMETRY, queue_size=64)]
    outputs: ClassVar[list[Output]] = [Output("example/distance", msgs.STRING, qos="reliable")]

    def __init__(self) -> None:
        self.last: tuple[float, float] | None = None
        self.distance_m = 0.0

    def step(self, io: NodeIO) -> None:
        grew = False
        for m in io.take("odom"):
            x, y = m.pose.pose.position.x, m.pose.pose.position.y
            if self.last is not None:
                self.distance_m += math.hypot(x - self.last[0], y - self.last[1])
                grew = True
            self.last = (x, y)
        if grew:
            io.publish("example/distance", msgs.string(f"{self.distance_m:.6f}"))


def main(argv: list[str] | None = None) -> int:
    """The node as its own process: ``bridge.process`` with this node and the given options."""
    from bridge.process import main as run_node

    return run_node(["--node", f"{__name__}:DistanceNode", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
