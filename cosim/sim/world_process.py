"""The world process: MuJoCo physics, the emulated SCOUT base, sim time, episodes, faults.

The world is the lockstep master (it owns sim time). Per tick it applies the newest
``scout/cmd_vel`` to the base (the base's own 0.5 s watchdog stops it when commands stop),
steps physics, and publishes wheel odometry ``scout/odom``, ``sim/clock``, the render state
``sim/state`` for the sensor processes, scoring data under ``sim/ground_truth``, and the
*privileged* dock pose on ``scout/oracle/dock_pose`` (the one named channel through which
the simulation leaks ground truth; only the ``expert`` policy reads it).

An episode begins with a ``sim/episode`` "begin" message (scene arguments and start pose,
so sensor processes rebuild the same scene) and a docking start request on
``scout/dock/start``; it ends, at a deterministic tick, when the docking status reports
``docked``/``failed`` (plus a short settle time) or at the scenario's timeout.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from bridge import messages as msgs
from bridge.geometry import se2_relative, wrap_angle_atan2
from bridge.node import Input, Node, NodeIO, Output

log = logging.getLogger(__name__)

TICK_DT_S = 0.02  # control period of the world and the lockstep tick
REJOIN_TIMEOUT_S = 30.0  # wall seconds an episode waits for a restarting participant
START_DELAY_S = 0.3  # docking request this long after an episode begins (sensors warm up)
SETTLE_S = 0.5  # after docked/failed, keep simulating this long before scoring
TRACE_PERIOD_S = 0.1
ORACLE_PERIOD_S = 0.1
MISSION_RETRY_S = 1.0  # docking server idle this long after a request: ask again
MISSION_MAX_RETRIES = 3
#: Failures a supervisor may end an episode with (:meth:`WorldNode.end_episode_early`).
ABORT_REASONS = ("stalled",)


def episode_verdict(
    docked: bool, collisions: list[str], end_reason: str | None, status: Any
) -> tuple[bool, str | None]:
    """``(success, failure)`` of an episode (docs/architecture.md, "Docking success").

    ``docked``: the world's docking test at the end; ``end_reason``: why the episode ended early
    (``timeout`` or one of :data:`ABORT_REASONS`), None when the docking server ended it;
    ``status``: the last ``dock/status`` (None without a controller). A robot that stands docked
    while its docking server reports a failure has not docked: the server's client (a behaviour
    tree, an operator) acts on the failure, not on the pose.
    """
    aborted = end_reason in ("timeout", *ABORT_REASONS)
    server_failed = status is not None and status.phase == "failed"
    if docked and not collisions and not aborted and not server_failed:
        return True, None
    if aborted:
        return False, end_reason
    if collisions:
        return False, "collision"
    if status is not None and status.result_code not in ("", "success"):
        return False, status.result_code
    return False, "not_docked"


@dataclass
class EpisodeSpec:
    index: int
    seed: int
    scene: str
    randomize: dict[str, Any]
    start: dict[str, Any]  # distance_m / bearing_deg / heading_deg ranges
    timeout_s: float
    faults: list[dict[str, Any]] = field(default_factory=list)
    position_tol_m: float = 0.05
    heading_tol_deg: float = 5.0

    @classmethod
    def from_scenario(cls, scenario, index: int) -> EpisodeSpec:
        sd = scenario.to_dict()
        return cls(
            index=index,
            seed=scenario.seed + index,
            scene=scenario.world.scene,
            randomize=sd["world"]["randomize"],
            start=sd["robot"]["start"],
            timeout_s=scenario.pass_.timeout_s,
            faults=sd["faults"],
            position_tol_m=scenario.pass_.final_position_error_m,
            heading_tol_deg=scenario.pass_.final_heading_error_deg,
        )


_CORE_STATE = ("time", "qpos", "mocap_pos", "mocap_quat")


def full_render_state(world) -> dict[str, np.ndarray]:
    """The world's render state plus what lighting/obstacle faults change (cosim.faults)."""
    from cosim.faults import render_state_extra

    return {**world.render_state(), **render_state_extra(world.model)}


def pack_render_state(state: dict[str, np.ndarray]) -> dict[str, Any]:
    keys = [k for k in state if k not in _CORE_STATE]
    flat = [np.asarray(state[k], dtype=np.float64).reshape(-1) for k in keys]
    return {
        "qpos": state["qpos"],
        "mocap_pos": state["mocap_pos"].reshape(-1),
        "mocap_quat": state["mocap_quat"].reshape(-1),
        "look_keys": keys,
        "look_sizes": np.array([f.size for f in flat], dtype=np.uint32),
        "look_values": np.concatenate(flat) if flat else np.zeros(0),
    }


def unpack_render_state(msg: Any, template: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Inverse of :func:`pack_render_state`, shaped and typed like the receiver's own render state."""
    out = {
        "time": np.array([msgs.stamp_s(msg.header)]),
        "qpos": np.asarray(msg.qpos, dtype=np.float64),
        "mocap_pos": np.asarray(msg.mocap_pos, dtype=np.float64).reshape(-1, 3),
        "mocap_quat": np.asarray(msg.mocap_quat, dtype=np.float64).reshape(-1, 4),
    }
    values = np.asarray(msg.look_values)
    pos = 0
    for key, size in zip(msg.look_keys, msg.look_sizes, strict=True):
        size = int(size)
        ref = template.get(key)
        if ref is None or ref.size != size:
            raise ValueError(
                f"sim/state field {key!r} has {size} values, this scene needs "
                f"{None if ref is None else ref.size} (sensor and world built different scenes?)"
            )
        out[key] = values[pos : pos + size].reshape(ref.shape).astype(ref.dtype)
        pos += size
    return out


def build_world(spec_scene: str, seed: int, randomize: dict[str, Any]):
    """A fresh :class:`~cosim.sim.world.World` of the scene draw ``(scene, seed, randomize)``.

    In one process the world, camera and LiDAR nodes of an in-process run each need the same
    draw (0.3 s a compile, a third of a dataset sample's wall time before this cache): it is
    compiled once and every caller gets its own copy of the model (``copy.copy`` of an
    ``MjModel`` is a bit-exact deep copy, < 1 ms), so faults that edit one node's model leave
    the others' alone.
    """
    from cosim.sim.world import World

    key = (spec_scene, int(seed), json.dumps(randomize, sort_keys=True, default=str))
    pristine = _SCENE_CACHE.pop(key, None)
    if pristine is None:
        from cosim.sim.scenes import build_scene

        pristine = build_scene(spec_scene, seed, randomize)
    _SCENE_CACHE[key] = pristine  # most recent last
    while len(_SCENE_CACHE) > _SCENE_CACHE_SIZE:
        _SCENE_CACHE.pop(next(iter(_SCENE_CACHE)))
    build = dataclasses.replace(
        pristine,
        model=copy.copy(pristine.model),
        obstacles=list(pristine.obstacles),
        info=copy.deepcopy(pristine.info),
    )
    return World(build)


_SCENE_CACHE: dict[tuple[str, int, str], Any] = {}
_SCENE_CACHE_SIZE = 2


class WorldNode(Node):
    name = "world"
    period_s = 0.0
    inputs: ClassVar[list[Input]] = [
        Input("cmd_vel", msgs.TWIST),
        Input("dock/status", msgs.DOCK_STATUS),
        Input("dock/plan", msgs.PATH),
    ]
    outputs: ClassVar[list[Output]] = [
        Output("/sim/clock", msgs.CLOCK),
        Output("/sim/state", msgs.SIM_STATE),
        Output("/sim/ground_truth", msgs.GROUND_TRUTH),
        Output("/sim/episode", msgs.EPISODE_CONTROL),
        Output("/sim/events", msgs.EVENT),
        Output("odom", msgs.ODOMETRY, qos="sensor"),
        Output("dock/start", msgs.DOCK_COMMAND, qos="command"),
        Output("oracle/dock_pose", msgs.POSE_STAMPED),
        Output("battery_state", msgs.BATTERY_STATE, qos="sensor"),
    ]

    def __init__(
        self,
        episodes: list[EpisodeSpec] | list[dict] | None = None,
        tick_dt_s: float = TICK_DT_S,
        faults: tuple = (),
        base: str = "direct",
        can_channel: str = "can0",
    ):
        from cosim.sim.virtual_base import BASES

        if base not in BASES:
            raise ValueError(f"WorldNode: base must be one of {', '.join(BASES)}, got {base!r}")
        self.base = base
        self.virtual_base = None
        self._physics_s = 0.0  # wall time in World.step (profiling: timings())
        if base == "can":
            from bridge.hardware.can_carrier import carrier_ports
            from cosim.sim.virtual_base import VirtualScoutBase

            # The world is the device end of the bus: frames in on to_can_bus, feedback out on
            # from_can_bus; the robot's base node publishes odom and reads cmd_vel instead.
            self.virtual_base = VirtualScoutBase(tick_dt_s)
            tx, rx = carrier_ports(can_channel, end="device")
            self.can_tx, self.can_rx = tx.name, rx.name
            self.inputs = [rx, *(i for i in type(self).inputs if i.name != "cmd_vel")]  # type: ignore[misc]
            # The base node also publishes battery_state, from the BMS frame the virtual base sends.
            robot_side = ("odom", "battery_state")
            self.outputs = [*(o for o in type(self).outputs if o.name not in robot_side), tx]  # type: ignore[misc]
        self.queue = [e if isinstance(e, EpisodeSpec) else EpisodeSpec(**e) for e in (episodes or [])]
        self.fault_list = tuple(faults)
        self.tick_dt_s = tick_dt_s
        self.world = None
        self.episode: EpisodeSpec | None = None
        self.results: list[dict[str, Any]] = []
        self.finished = False
        self.faults = None
        # /sim/state (render state + IMU samples) only feeds the simulated camera and LiDAR; a
        # supervisor that knows none of them runs any more turns it off (dataset generation).
        self.publish_sim_state = True
        self._reset_episode_state()

    def _reset_episode_state(self) -> None:
        self.t0 = 0.0
        self.started = False
        self.end_at: float | None = None
        self.end_reason: str | None = None
        self.last_status: Any = None
        self.trace: dict[str, list] = {"t": [], "gt": [], "odom": []}
        self.plans: list[list[list[float]]] = []
        self.events: list[dict[str, Any]] = []
        self.path_length = 0.0
        self._last_xy: tuple[float, float] | None = None
        self._next_trace = 0.0
        self._next_oracle = 0.0
        self.start_pose = (0.0, 0.0, 0.0)
        self._start_sent_at = 0.0
        self._mission_retries = 0

    # --- episodes ---

    @property
    def episode_pending(self) -> bool:
        """The next tick begins an episode (none runs and one is queued)."""
        return self.episode is None and bool(self.queue)

    def begin(self, io: NodeIO, spec: EpisodeSpec) -> None:
        self.episode = spec
        self._reset_episode_state()
        self.world = build_world(spec.scene, spec.seed, spec.randomize)
        if self.virtual_base is not None:
            self.virtual_base.attach(self.world)
        rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 0xD0C]))
        self.start_pose = self.world.sample_start(spec.start, rng)
        self.world.reset(self.start_pose)
        self.faults = None
        if self.fault_list:
            from cosim.faults import WorldFaults

            self.faults = WorldFaults(
                self.fault_list,
                self.world,
                np.random.default_rng(np.random.SeedSequence([spec.seed, 0xFA17])),
            )
        self.t0 = io.now
        desc = {
            **asdict(spec),
            "start_pose": list(self.start_pose),
            "dock_pose": list(self.world.build.dock_pose),
            "docked_pose": list(self.world.build.docked_pose()),
            "t0": io.now,
        }
        self._publish_episode(io, "begin", spec, desc)
        log.info(
            "episode %d: scene %s seed %d start %s",
            spec.index,
            spec.scene,
            spec.seed,
            tuple(round(v, 3) for v in self.start_pose),
        )

    def end_episode_early(self, now: float, reason: str) -> bool:
        """End the running episode now as a failure ``reason`` (one of :data:`ABORT_REASONS`).

        For a supervisor that sees the episode cannot succeed any more (the dataset generator's
        stall check). Ignored (False) when no episode runs or it is already ending.
        """
        if reason not in ABORT_REASONS:
            raise ValueError(f"end_episode_early: reason must be one of {ABORT_REASONS}, got {reason!r}")
        if self.episode is None or self.end_at is not None:
            return False
        self.end_at, self.end_reason = now, reason
        return True

    def _finish(self, io: NodeIO) -> None:
        w, spec = self.world, self.episode
        if self.faults is not None:
            for ev in self.faults.finish(io.now - self.t0):
                self.events.append(ev.to_dict())
        ds = w.docking_state()
        collisions = [c.geom for c in w.collisions()]
        status = self.last_status
        success, failure = episode_verdict(bool(ds.success), collisions, self.end_reason, status)
        result = {
            "index": spec.index,
            "seed": spec.seed,
            "success": success,
            "final_position_error_m": float(ds.position_error_m),
            "final_heading_error_deg": float(math.degrees(abs(ds.heading_error_rad))),
            "sim_time_s": round(io.now - self.t0, 6),
            "path_length_m": float(self.path_length),
            "collisions": len(collisions),
            "failure": failure,
            "collided_with": collisions,
            "plates_touching": dict(ds.plates_touching),
            "dock_status": None
            if status is None
            else {
                "phase": status.phase,
                "result_code": status.result_code,
                "message": status.message,
                "retries": int(status.retries),
            },
            "start_pose": list(self.start_pose),
            "dock_pose": list(w.build.dock_pose),
            "trace": self.trace,
            "plans": self.plans,
            "events": self.events,
            # clutter and the dock housing in full sizes (the scene's footprints keep half extents),
            # plus what faults placed
            "obstacles": [
                {"name": o.name, "center": [o.x, o.y], "size": [2 * o.hx, 2 * o.hy], "yaw": o.yaw}
                for o in getattr(w.build, "obstacles", [])
            ]
            + (list(self.faults.footprints) if self.faults is not None else []),
            "room": list(w.build.room),
        }
        self.results.append(result)
        self._publish_episode(
            io, "end", spec, {k: v for k, v in result.items() if k not in ("trace", "plans")}
        )
        log.info(
            "episode %d done: success=%s failure=%s err=%.3f m %.1f deg",
            spec.index,
            success,
            failure,
            result["final_position_error_m"],
            result["final_heading_error_deg"],
        )
        self.episode = None

    # --- per tick ---

    def step(self, io: NodeIO) -> None:
        io.publish("/sim/clock", msgs.clock(io.now))
        if self.episode is None:
            if not self.queue:
                self.finished = True
                return
            self.begin(io, self.queue.pop(0))
        w = self.world
        t_ep = io.now - self.t0
        if self.virtual_base is None:
            for cmd in io.take("cmd_vel"):
                w.set_cmd(cmd.linear.x, cmd.angular.z)
        else:
            self._step_can(io)
        for st in io.take("dock/status"):
            self.last_status = st
            if st.phase in ("docked", "failed") and self.end_at is None and self.started:
                self.end_at = io.now + SETTLE_S
                self.end_reason = st.phase
        for plan in io.take("dock/plan"):
            xy, yaw = msgs.path_to_arrays(plan)
            gt = w.ground_truth()
            c, s = math.cos(gt.yaw), math.sin(gt.yaw)
            world_xy = np.stack([gt.x + c * xy[:, 0] - s * xy[:, 1], gt.y + s * xy[:, 0] + c * xy[:, 1]], 1)
            self.plans.append(world_xy.round(4).tolist())
        if self.faults is not None:
            for ev in self.faults.apply(t_ep):
                self.events.append(ev.to_dict())
                io.publish(
                    "/sim/events",
                    msgs.make(
                        msgs.EVENT,
                        header=io.now,
                        source="world",
                        kind=ev.kind,
                        detail_json=json.dumps(ev.to_dict()),
                    ),
                )
        if not self.started and t_ep >= START_DELAY_S - 1e-9:
            self.started = True
            self._send_start(io, self.episode.index + 1)
        elif (
            self.started
            and self.end_at is None
            and self.last_status is not None
            and self.last_status.phase == "idle"
            and io.now - self._start_sent_at >= MISSION_RETRY_S - 1e-9
            and self._mission_retries < MISSION_MAX_RETRIES
        ):
            # The docking server came back without the goal (e.g. a restarted controller): the
            # mission layer asks again, as a Nav2 client re-sends an aborted action goal.
            self._mission_retries += 1
            rid = self.episode.index + 1 + 1000 * self._mission_retries
            self.events.append(
                {"t_s": round(t_ep, 3), "kind": "mission", "phase": "retry", "request_id": rid}
            )
            self._send_start(io, rid)
        t0 = time.perf_counter()
        w.step(self.tick_dt_s)
        self._physics_s += time.perf_counter() - t0
        self._publish_state(io, t_ep)
        if self.end_at is None and t_ep >= self.episode.timeout_s:
            self.end_at, self.end_reason = io.now, "timeout"
        if self.end_at is not None and io.now >= self.end_at - 1e-9:
            self._finish(io)

    def _step_can(self, io: NodeIO) -> None:
        """CAN base, before physics: the host's frames take effect now, then the feedback of now.

        Both describe the tick boundary ``io.now``: the commands the base node sent while handling
        the previous tick, and the state the next physics step starts from (module docstring of
        :mod:`cosim.sim.virtual_base`).
        """
        from bridge.hardware.can_carrier import frame_to_msg, msg_to_frame

        vb = self.virtual_base
        for msg in io.take(self.can_rx):
            vb.receive(msg_to_frame(msg), io.now)
        for frame in vb.feedback(io.now):
            io.publish(self.can_tx, frame_to_msg(frame, io.now))

    def _publish_state(self, io: NodeIO, t_ep: float) -> None:
        w = self.world
        now = io.now + self.tick_dt_s  # state after this tick's physics
        odom = self.faults.odometry() if self.faults is not None else w.odometry()
        if self.virtual_base is None:  # with the CAN base, the robot's base node publishes odom
            io.publish(
                "odom",
                msgs.odometry(
                    now,
                    odom.x,
                    odom.y,
                    odom.yaw,
                    odom.v,
                    odom.w,
                    pose_cov_diag=(1e-3, 1e-3, 1e6, 1e6, 1e6, 5e-3),
                    twist_cov_diag=(1e-3, 1e-3, 1e6, 1e6, 1e6, 4e-3),
                ),
            )
        if self.publish_sim_state:
            self._publish_sim_state(io, now)
        gt = w.ground_truth()
        ds = w.docking_state()
        if self._last_xy is not None:
            self.path_length += math.hypot(gt.x - self._last_xy[0], gt.y - self._last_xy[1])
        self._last_xy = (gt.x, gt.y)
        if t_ep + 1e-9 >= self._next_trace:
            self._next_trace += TRACE_PERIOD_S
            self.trace["t"].append(round(t_ep, 4))
            self.trace["gt"].append([round(gt.x, 4), round(gt.y, 4), round(gt.yaw, 4)])
            self.trace["odom"].append([round(odom.x, 4), round(odom.y, 4), round(odom.yaw, 4)])
            dx, dy, dyaw = w.build.dock_pose
            io.publish(
                "/sim/ground_truth",
                msgs.make(
                    msgs.GROUND_TRUTH,
                    header=msgs.header(now, "world"),
                    episode=self.episode.index,
                    robot_x=gt.x,
                    robot_y=gt.y,
                    robot_yaw=gt.yaw,
                    dock_x=dx,
                    dock_y=dy,
                    dock_yaw=dyaw,
                    contact=any(ds.plates_touching.values()),
                    docked=bool(ds.success),
                    position_error_m=float(ds.position_error_m),
                    heading_error_deg=float(math.degrees(abs(ds.heading_error_rad))),
                    collisions=[c.geom for c in w.collisions()],
                ),
            )
        if self.virtual_base is None:
            # The base's BMS reports charging once both charging plates conduct (as the real dock
            # does); with the CAN base that report is its BMS frame, and the base node publishes it.
            io.publish("battery_state", msgs.battery_state(now, all(ds.plates_touching.values())))
        if t_ep + 1e-9 >= self._next_oracle:
            self._next_oracle += ORACLE_PERIOD_S
            rel = se2_relative((gt.x, gt.y, gt.yaw), w.build.dock_pose, wrap=wrap_angle_atan2)
            if self.faults is not None:
                # The oracle stands for "dock pose from the map + the robot's localization": with a
                # pose_drift fault the robot believes it stands at offset o in its true start frame,
                # so the dock appears at o^-1 * rel (the paper's motivating failure).
                ox, oy, oyaw = self.faults.believed_start_offset()
                if (ox, oy, oyaw) != (0.0, 0.0, 0.0):
                    rel = se2_relative((ox, oy, oyaw), rel, wrap=wrap_angle_atan2)
            io.publish("oracle/dock_pose", msgs.pose_stamped(now, *rel, frame_id="base_link"))

    def _publish_sim_state(self, io: NodeIO, now: float) -> None:
        """``/sim/state``: what the sensor processes render and sample (poses, lights, IMU samples)."""
        w = self.world
        packed = pack_render_state(full_render_state(w))
        t_imu, gyro, acc = w.imu_samples()
        imu = (
            np.concatenate(
                [
                    np.asarray(t_imu).reshape(-1, 1) + (io.now - w.time + self.tick_dt_s),
                    np.asarray(gyro).reshape(-1, 3),
                    np.asarray(acc).reshape(-1, 3),
                ],
                axis=1,
            )
            if len(t_imu)
            else np.zeros((0, 7))
        )
        io.publish(
            "/sim/state",
            msgs.make(
                msgs.SIM_STATE,
                header=msgs.header(now, "world"),
                tick=io.tick,
                episode=self.episode.index,
                imu_samples=imu.reshape(-1),
                **packed,
            ),
        )

    def _publish_episode(self, io: NodeIO, command: str, spec: EpisodeSpec, payload: dict[str, Any]) -> None:
        """``sim/episode`` begin/end: the episode as JSON text (never pickle)."""
        io.publish(
            "/sim/episode",
            msgs.make(
                msgs.EPISODE_CONTROL,
                header=io.now,
                command=command,
                episode=spec.index,
                seed=spec.seed,
                config_json=json.dumps(payload),
            ),
        )

    def _send_start(self, io: NodeIO, request_id: int) -> None:
        self._start_sent_at = io.now
        io.publish(
            "dock/start",
            msgs.make(msgs.DOCK_COMMAND, header=io.now, command="start", request_id=request_id),
        )

    def timings(self) -> dict[str, float]:
        return {"physics": self._physics_s}

    def stop(self, io: NodeIO) -> None:
        if self.world is not None:
            self.world.set_cmd(0.0, 0.0)


def main(argv: list[str] | None = None) -> int:
    """``python -m cosim.sim.world_process --scenario FILE --participants a,b --results FILE``."""
    import argparse
    import sys

    from bridge.malloc import tune_malloc

    tune_malloc()
    from bridge.zenoh_config_file import ZENOH_CONFIG_HELP, ZenohConfigError, overlay_from_arg
    from cosim.scenario import ScenarioError, load_scenario
    from runtime.clock import ParticipantsMissing, master_process

    parser = argparse.ArgumentParser(description="The world process (lockstep master) of a cosim run.")
    parser.add_argument("--scenario", required=True, help="scenario file (YAML)")
    parser.add_argument("--episodes", type=int, default=None, help="override the scenario's episode count")
    parser.add_argument("--first-episode", type=int, default=0, help="index of the first episode to run")
    parser.add_argument("--participants", default="", help="comma-separated node names the ticks wait for")
    parser.add_argument("--results", required=True, help="JSON-lines file, one line per finished episode")
    parser.add_argument(
        "--deadline-s", type=float, default=10.0, help="seconds a participant may take to acknowledge a tick"
    )
    parser.add_argument("--connect", action="append", default=[], help="Zenoh router endpoint to join")
    parser.add_argument("--prefix", default="", help="run prefix in front of every key")
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    parser.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_CONFIG_HELP)
    parser.add_argument("--log-level", default="INFO", help="logging level (DEBUG, INFO, WARNING, ...)")
    parser.add_argument(
        "--base",
        choices=["direct", "can"],
        default="direct",
        help="direct: the world obeys cmd_vel and publishes odom; can: it answers on CAN frames as a "
        "SCOUT Mini (the robot's base node runs beside it)",
    )
    parser.add_argument("--can-channel", default="can0", help="carrier channel of the CAN base's frames")
    parser.add_argument(
        "--rejoin",
        default="",
        help="comma-separated participants the launcher restarts when they die: an episode does not "
        "begin while one of them is down (it would miss the episode's begin message)",
    )
    parser.add_argument(
        "--rejoin-timeout-s",
        type=float,
        default=REJOIN_TIMEOUT_S,
        help="wall seconds an episode waits for a restarting participant before it begins without it",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        scenario = load_scenario(args.scenario).with_overrides(episodes=args.episodes, seed=args.seed)
        overlay = overlay_from_arg(args.zenoh_config, args.connect)
    except (ScenarioError, ZenohConfigError) as err:
        log.error("%s", err)
        return 2
    specs = [EpisodeSpec.from_scenario(scenario, i) for i in range(args.first_episode, scenario.episodes)]
    try:
        node = WorldNode(specs, faults=scenario.faults, base=args.base, can_channel=args.can_channel)
    except ValueError as err:
        log.error("%s", err)
        return 2
    participants = [p for p in args.participants.split(",") if p]
    try:
        with master_process(
            node,
            connect=args.connect,
            prefix=args.prefix,
            participants=participants,
            dt=TICK_DT_S,
            deadline_s=args.deadline_s,
            namespace=scenario.robot.namespace,
            seed=scenario.seed,
            lockstep=scenario.mode == "lockstep",
            realtime=scenario.mode == "realtime",
            overlay=overlay,
        ) as (master, stop):
            rejoin = [p for p in args.rejoin.split(",") if p]
            with open(args.results, "a") as out:
                run_episodes(node, master, stop.event, out, rejoin, args.rejoin_timeout_s)
    except ParticipantsMissing as err:
        log.error("%s", err)
        return 1
    return 0


def run_episodes(node: WorldNode, master, stop, out, rejoin: list[str], rejoin_timeout_s: float) -> None:
    """Step the lockstep master until every episode is done (or ``stop`` is set), writing each
    finished episode's result as one JSON line to ``out``. Before a tick that begins an episode,
    the restarting participants among ``rejoin`` that are down are waited for
    (:func:`wait_for_rejoin`).

    Once written, a result keeps only its scalars in memory (:data:`RESULT_DETAIL_KEYS` dropped):
    the trace and plans of every episode held for the whole run made the world process grow by
    about 0.14 MB an episode, which a 100-episode soak reads as a leak.
    """
    written = 0
    wall0 = time.perf_counter()
    while not node.finished and not stop.is_set():
        if node.episode_pending:
            wait_for_rejoin(master.barrier, rejoin, rejoin_timeout_s)
        master.step()
        while written < len(node.results):
            result = node.results[written]
            result["wall_time_s"] = time.perf_counter() - wall0
            out.write(json.dumps(result) + "\n")
            out.flush()
            node.results[written] = {k: v for k, v in result.items() if k not in RESULT_DETAIL_KEYS}
            written += 1
            wall0 = time.perf_counter()


RESULT_DETAIL_KEYS = frozenset({"trace", "plans", "events", "obstacles", "collided_with", "room"})
"""The per-episode result fields that grow with the episode (time series, plans, the scene's
outlines): written to the results file, not kept by the world process afterwards."""


def wait_for_rejoin(barrier, names: list[str], timeout_s: float) -> list[str]:
    """Before an episode begins: wait (wall time) for each of ``names`` that is down to come back.

    A participant the launcher restarts is down for a few wall seconds while lockstep time runs
    on without it; an episode begun in that gap is lost as well, since the restarted process
    rebuilds its scene from the episode's begin message and would have missed it. Sim time does
    not advance while waiting, so the run stays a function of scenario and seed. Returns who is
    still down after ``timeout_s`` (the episode then begins without them, as before).
    """
    down = [p for p in names if p not in barrier.alive]
    if not down:
        return []
    log.warning("waiting up to %.0f s for restarting participant(s) %s to rejoin", timeout_s, down)
    t0 = time.monotonic()
    missing = barrier.wait_alive(timeout_s, down)
    if missing:
        log.error("participant(s) %s did not come back within %.0f s", missing, timeout_s)
    else:
        log.info("participant(s) %s back after %.1f s", down, time.monotonic() - t0)
    return missing


if __name__ == "__main__":
    import sys

    sys.exit(main())
