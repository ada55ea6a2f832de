"""A policy swapped in: "turn, drive straight, turn" to the docked pose, registered by name.

    python -m examples.straight_policy            # runs examples/one_fault.yaml with it, in-process

A policy is a config dataclass registered under a name (``policies.registry.register_policy``)
and a planner the policy node runs. This one reads the simulator's true dock pose
(``reads_oracle=True``, as the expert does) and plans a turn in place toward the docked pose, a
straight line to it, and a turn onto the dock's axis; the controller (EKF, DWA, docking phases)
drives it unchanged. A policy shipped with the project also lists its module in
``policies.registry._BUILTIN_MODULES`` so that every process of a multi-process run knows it.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bridge import messages as msgs
from policies.planners import Planner
from policies.registry import register_policy

NAME = "example_straight"
SCENARIO = Path(__file__).with_name("one_fault.yaml")


@register_policy(NAME, planner="examples.straight_policy:StraightPlanner", reads_oracle=True)
@dataclass(frozen=True)
class StraightConfig:
    """``step_m``: spacing of the plan's poses along the straight line."""

    step_m: float = 0.05
    contact_offset_m: float = 0.35


def straight_plan(dock: tuple[float, float, float], offset_m: float, step_m: float):
    """(xy (L, 2), yaw (L,)) in the robot frame: turn to the docked pose, straight to it, turn."""
    dx, dy, dth = dock
    gx, gy = dx + offset_m * math.cos(dth), dy + offset_m * math.sin(dth)
    g_yaw = math.atan2(math.sin(dth + math.pi), math.cos(dth + math.pi))  # facing the dock
    heading = math.atan2(gy, gx)
    n = max(2, int(math.hypot(gx, gy) / step_m) + 1)
    line = np.linspace([0.0, 0.0], [gx, gy], n)
    xy = np.vstack([[0.0, 0.0], line, [gx, gy]])
    yaw = np.concatenate([[0.0], np.full(n, heading), [g_yaw]])
    return xy, yaw


class StraightPlanner(Planner):
    """One plan per docking request, from the newest oracle dock pose."""

    def step(self, io: Any, status: Any, wanted: tuple[int, int]) -> None:
        from policies.nodes import ORACLE_TOPIC

        if self.node.planned_for_request == wanted:
            return
        item = io.latest_with_time(ORACLE_TOPIC)
        if item is None:
            return
        msg, stamp = item
        dock = (msg.pose.position.x, msg.pose.position.y, msgs.yaw_from_quat(msg.pose.orientation))
        xy, yaw = straight_plan(dock, self.config.contact_offset_m, self.config.step_m)
        self.node.publish_plan(io, stamp, xy, yaw)
        self.node.planned_for_request = wanted


def main(argv: list[str] | None = None) -> int:
    """Run the example scenario with this policy in-process; exit 0 when it docked."""
    from cosim.run.graph import run_in_process
    from cosim.scenario import load_scenario

    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else SCENARIO
    (result,) = run_in_process(load_scenario(path), policy=NAME, with_camera=False)
    print(
        f"{NAME} on {path.name}: {'docked' if result['success'] else 'not docked'}, final error "
        f"{result['final_position_error_m'] * 100:.1f} cm / {result['final_heading_error_deg']:.1f} deg"
    )
    return 0 if result["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
