"""Closed-loop runs: the process graph of a scenario, in-process or as real processes.

The same node classes make up both: ``world`` (master), ``camera``, ``lidar``, ``policy``,
``controller`` (+ ``recorder`` when running as processes). In-process runs use the
in-memory bus and the same lockstep runtimes (dataset generation, fast tests); ``cosim run``
launches every box as its own OS process over Zenoh.
"""

from __future__ import annotations

import functools
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bridge.node import Node, NodeRuntime
from bridge.transport import LocalBus
from cosim.scenario import Scenario
from cosim.sim.world_process import TICK_DT_S, EpisodeSpec, WorldNode
from runtime.clock import LocalBarrier, LockstepMaster

log = logging.getLogger(__name__)

PARTICIPANTS = ("camera", "lidar", "policy", "controller")
CAN_CHANNEL = "can0"  # carrier channel of the CAN base's frames (topics scout/can0/{to,from}_can_bus)


def participants(base: str = "direct") -> tuple[str, ...]:
    """The lockstep participants of a run: with the CAN base the robot's base node is one more."""
    return (*PARTICIPANTS, "base") if base == "can" else PARTICIPANTS


def sim_base_params(channel: str = CAN_CHANNEL) -> dict[str, Any]:
    """ScoutBaseNode parameters for the CAN base in simulation: the robot launch file's, on the carrier.

    Limits, timeouts and hold times are the robot's own (one source: launch_robot.yaml); only the
    bus differs: frames travel as can_msgs/Frame to the world's virtual SCOUT.
    """
    from robots.scout_mini import LAUNCH_PATH
    from runtime.launcher import load_launch

    base = next((s for s in load_launch(LAUNCH_PATH) if s.name == "base"), None)
    if base is None:
        raise ValueError(f"{LAUNCH_PATH}: no node named 'base'")
    params = {k: v for k, v in base.params.items() if k not in ("interface", "channel", "bitrate")}
    return {**params, "interface": "can_msgs", "channel": channel}


# The robot side aims this far past first plate contact: the charging contacts are spring-loaded
# (5 mm travel); the controller stops when the charger reports contact (battery_state).
CONTACT_OVERDRIVE_M = 0.012


def contact_offset_m(scenario: Scenario) -> float:
    """base_link -> dock mouth distance the robot side aims for (robot + dock geometry, overdrive)."""
    from cosim.sim.scenes import DOCK_PLATE_FRONT_X
    from robots.scout_mini import load_params

    return float(DOCK_PLATE_FRONT_X + load_params().contact_front_x_m - CONTACT_OVERDRIVE_M)


def camera_extrinsic() -> list[list[float]]:
    """T_base_camera for the policy node: the robot description's (params.yaml), as on the robot.

    The simulated camera is mounted from the same entries; :func:`simulated_camera_extrinsic`
    reads the mount back from the compiled model, and a test holds the two equal.
    """
    from robots.scout_mini import T_base_camera

    return [[round(v, 9) + 0.0 for v in row] for row in T_base_camera()]  # + 0.0: no -0.0


def simulated_camera_extrinsic() -> list[list[float]]:
    """T_base_camera of the simulated mount, read from MuJoCo's kinematics (a fresh copy)."""
    return [list(row) for row in _camera_extrinsic()]


@functools.cache
def _camera_extrinsic() -> tuple[tuple[float, ...], ...]:
    # Built once per process: it compiles a scene and opens a renderer (0.2 s per dataset sample).
    from cosim.sim.scenes import build_scene
    from cosim.sim.sensors.d455 import D455
    from cosim.sim.world import World

    w = World(build_scene("empty", 0, {"textures": False, "lighting": False, "clutter": 0}))
    w.reset((0.0, 0.0, 0.0))
    cam = D455(w.model, w.data)
    try:
        return tuple(tuple(row) for row in cam.T_base_camera().round(6).tolist())
    finally:
        cam.close()


@dataclass
class GraphSpec:
    """Parameters of each node of a run (identical in-process and as processes)."""

    scenario: Scenario
    policy: str
    scenario_path: str | None = None
    camera: dict[str, Any] = field(default_factory=dict)
    with_camera: bool = True
    base: str = "direct"

    def node_params(self) -> dict[str, dict[str, Any]]:
        from policies.registry import reads_oracle

        off = contact_offset_m(self.scenario)
        cam, lid = self.scenario.sensors.camera, self.scenario.sensors.lidar
        d455 = {
            "width": cam.width,
            "height": cam.height,
            "color_rate_hz": cam.rate_hz,
            "depth_rate_hz": cam.rate_hz,
            **self.camera,
        }
        params = {
            "camera": {"scenario": self.scenario_path, "d455": d455},
            "lidar": {
                "scenario": self.scenario_path,
                "mid360": {"rate_hz": lid.rate_hz, "point_rate_hz": lid.points_per_s},
            },
            "policy": {
                "policy": self.policy,
                "contact_offset_m": off,
                "T_base_camera": camera_extrinsic(),
                "policy_args": dict(self.scenario.policy_args),
            },
            # A perception policy starts blind when the dock is out of view: the controller first
            # turns the robot until the policy reports it in view (docking acquire phase), and seats
            # the charging contacts on a perceived, not a true, dock heading (seating). A retry
            # backs off 1 m, not 0.4: the re-plan is made from where perception works (a tag is
            # too close to see, DVDP's training starts end 1.2 m or more from the docked pose). The
            # dock is ignored as an obstacle in a larger box: a perceived plan may end 10 cm too
            # deep or to one side, and the face the robot must touch would be an obstacle.
            "controller": {"contact_offset_m": off}
            if reads_oracle(self.policy)
            else {"contact_offset_m": off, "docking": PERCEPTION_DOCKING},
        }
        if self.base == "can":
            params["base"] = sim_base_params()
            # The robot's contact path: the charging signal is the base node's (from the BMS frame
            # the virtual SCOUT sends), and docked needs it, as in the robot's launch description.
            ctrl = params["controller"]
            ctrl["docking"] = {**ctrl.get("docking", {}), "require_contact": True}
        return params


#: Docking parameters of every policy but the expert (see ``GraphSpec.node_params``).
PERCEPTION_DOCKING = {
    "acquire": True,
    "seat": True,
    "backoff_distance_m": 1.0,
    "dock_region_near_m": 0.25,
    "dock_region_side_m": 0.1,
}


def link_faults(scenario: Scenario) -> list:
    """The scenario's ``link`` faults as the transport's shaper takes them (as ``cosim run`` passes them)."""
    from bridge.link import LinkFault

    out = []
    for f in scenario.faults_of("link"):
        params = {k: v for k, v in vars(f.params).items() if v is not None}
        out.append(LinkFault.from_dict(params, at_s=f.at_s, duration_s=f.duration_s))
    return out


class InProcessUnsupported(ValueError):
    """A scenario an in-process run cannot run as its processes would (bad input: exit 2)."""


def in_process_problem(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in one process as it runs as processes, or None.

    Link faults are applied in-process by the same sender-side shaper; a node fault kills a
    process, and in one process there is none to kill: such a scenario is refused, never run
    without its fault (a silent pass the multi-process run would fail)."""
    for i, f in enumerate(scenario.faults):
        if f.kind == "node":
            return (
                f"{scenario.source or scenario.name}: faults[{i}] (node, kill {f.params.kill}) kills a "
                "process, and an in-process run has none: run it as processes (cosim run without "
                "--in-process, cosim suite)"
            )
    return None


def run_in_process(
    scenario: Scenario,
    policy: str | None = None,
    episodes: list[int] | None = None,
    camera: dict[str, Any] | None = None,
    with_camera: bool = True,
    bus: LocalBus | None = None,
    on_tick=None,
    results_path: Path | None = None,
    with_lidar: bool = True,
    controller_factory: Callable[..., Node] | None = None,
    base: str = "direct",
    with_link_faults: bool = True,
    step_times: dict[str, float] | None = None,
) -> list[dict[str, Any]]:
    """Run episodes of ``scenario`` with every node in this process on the in-memory bus.

    ``results_path``: append each finished episode there as one JSON line, as the world process
    does in a multi-process run (what finished survives a crash of a later episode).
    ``controller_factory(world_node, **controller_params)`` replaces the robot's controller node
    (the dataset's privileged expert: :class:`cosim.dataset.privileged_expert.PrivilegedControllerNode`);
    ``with_lidar=False`` leaves the LiDAR node out (for a controller that does not read it).
    ``base="can"``: the world answers on CAN and the robot's base node runs beside it
    (:mod:`cosim.sim.virtual_base`).
    ``with_link_faults``: apply the scenario's ``link`` faults (latency, loss) on the in-memory bus
    with the sender-side shaper a process uses (on by default, as in a multi-process run).
    A scenario with a node fault raises :class:`InProcessUnsupported` (:func:`in_process_problem`).
    ``step_times`` (profiling): accumulates each node's wall seconds on its ticks under its name,
    and the named parts a node measures (:meth:`bridge.node.Node.timings`) as ``name.part``.
    """
    problem = in_process_problem(scenario)
    if problem is not None:
        raise InProcessUnsupported(problem)
    from cosim.sim.sensor_nodes import CameraNode, LidarNode
    from policies.nodes import ControllerNode, PolicyNode

    policy = policy or scenario.policy
    graph = GraphSpec(scenario, policy, None, camera or {}, with_camera, base=base)
    params = graph.node_params()
    # In-process nodes get fault objects straight from the scenario (no file to reload).
    idx = episodes if episodes is not None else list(range(scenario.episodes))
    world = WorldNode(
        [EpisodeSpec.from_scenario(scenario, i) for i in idx],
        faults=scenario.faults,
        base=base,
        can_channel=CAN_CHANNEL,
    )
    bus = bus or LocalBus()
    seed = scenario.seed
    ns = scenario.robot.namespace
    parts = []
    if with_camera:
        cam = CameraNode(None, params["camera"]["d455"])
        cam._fault_list = scenario.faults
        parts.append(cam)
    if with_lidar:
        lid = LidarNode(None, params["lidar"]["mid360"])
        lid._fault_list = scenario.faults
        parts.append(lid)
    parts.append(PolicyNode(**params["policy"]))
    if controller_factory is None:
        parts.append(ControllerNode(**params["controller"]))
    else:
        parts.append(controller_factory(world, **params["controller"]))
    if base == "can":
        from bridge.hardware.scout_can import ScoutBaseNode

        parts.append(ScoutBaseNode(**params["base"]))
    links = link_faults(scenario) if with_link_faults else []
    # As in cosim run: the robot-side and sensor processes shape what they send, the world does not.
    master_rt = NodeRuntime(world, bus.transport(), namespace=ns, seed=seed)
    part_rts = [NodeRuntime(n, bus.transport(), namespace=ns, seed=seed, link_faults=links) for n in parts]
    master = LockstepMaster(master_rt, LocalBarrier(part_rts, step_times), TICK_DT_S, step_times=step_times)
    wall0 = time.perf_counter()
    done = 0
    try:
        while not world.finished:
            master.step()
            if on_tick is not None:
                on_tick(master, world)
            while done < len(world.results):
                world.results[done]["wall_time_s"] = time.perf_counter() - wall0
                wall0 = time.perf_counter()
                if results_path is not None:
                    with open(results_path, "a") as out:
                        out.write(json.dumps(world.results[done]) + "\n")
                done += 1
    finally:
        for rt in [master_rt, *part_rts]:
            rt.shutdown()
        if step_times is not None:
            for node in [world, *parts]:
                for part, seconds in node.timings().items():
                    key = f"{node.name}.{part}"
                    step_times[key] = step_times.get(key, 0.0) + seconds
    return world.results
