"""``cosim dataset generate``: the paper's virtual docking dataset from expert rollouts.

One sample = one expert episode (VPG + DWA, ``policy: expert``) run closed-loop with the
*same node classes* as ``cosim run`` (world, camera, LiDAR, policy, controller), in this
process on the in-memory bus (:func:`cosim.run.graph.run_in_process`, lockstep, no Zenoh).
From the episode it keeps:

- the colour + aligned depth frame the camera node published at docking start (the newest
  frame not later than the world state of the ``dock/start`` tick; the robot stands still
  until then), its ``camera_info`` and depth scale, tapped off the bus;
- the executed trajectory from ground truth (the world's 10 Hz trace, :data:`TRAJ_RATE_HZ`)
  in the start ``base_link`` frame, from the docking-start tick to the end of motion, and
  its fixed-length Q-point version (:func:`learning.data.resample_path`);
- an obstacle map rasterised directly in the start frame from the scene's footprints
  (clutter + dock housing) and room bounds (outside the room = occupied);
- metadata: scene, seeds, start pose relative to the dock, success, duration, and the
  failures of the attempts that were rejected before this one.

Determinism: sample ``i`` is a pure function of ``(seed, i)``. Attempt ``a`` of sample
``i`` draws everything (scene type, scene seed, clutter, camera imperfections, shadows,
the start pose via the episode seed) from ``SeedSequence([seed, i, a])``; a failed expert
episode is not a sample and attempt ``a + 1`` replaces it. So the dataset does not depend on
the number of workers, their scheduling, or interruptions.

Speed: once the start frame is captured the camera node leaves the lockstep barrier (the
expert and the controller never read camera topics, so the rollout is unchanged; the test
against the multi-process run over Zenoh checks that). Workers are separate processes
(``spawn``: MuJoCo/EGL contexts are created inside each), each with its own
:class:`learning.data.ShardWriter`; a killed run resumes with
:func:`~learning.data.cleanup_partial` + :func:`~learning.data.missing_sample_ids`.
The optional Ray path (``ray_address``) runs :func:`generate_ids`, the same function body
the local workers run, as remote tasks (the output folder must be shared by the nodes).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import multiprocessing as mp
import os
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from bridge import messages as msgs
from bridge.geometry import se2_relative, wrap_angle_exact
from bridge.malloc import tune_malloc
from bridge.transport import resolve_key
from cosim.scenario import SCENES
from cosim.sim.world_process import START_DELAY_S, TICK_DT_S, TRACE_PERIOD_S
from learning.data import (
    DEFAULT_NUM_POINTS,
    DatasetReader,
    Sample,
    ShardWriter,
    build_index,
    cleanup_partial,
    missing_sample_ids,
    read_dataset_info,
    resample_path,
    split_of,
    write_dataset_info,
)
from runtime.clock import timed

log = logging.getLogger(__name__)

#: The generator's name as every dataset.json records it: kept when the code moves.
GENERATOR = "cosim.dataset"
#: Rate of the recorded trajectory: the world's ground-truth trace (``TRACE_PERIOD_S``).
TRAJ_RATE_HZ = 1.0 / TRACE_PERIOD_S
MAP_RESOLUTION_M = 0.05
#: Border of free-space context around the room in the start-frame map (all occupied).
MAP_BORDER_M = 0.25
SUMMARY_FILE = "summary.json"
#: One line per generation run (start and end events): how the set was made, resumes included.
RUNS_FILE = "runs.jsonl"
#: Who drives the episodes: ``privileged`` reads the simulator's pose and obstacle geometry
#: (:mod:`cosim.dataset.privileged_expert`), ``sensors`` is the robot's own stack (wheel odometry +
#: IMU through the EKF, DWA on the simulated MID-360 cloud). Both plan with VPG on the true dock pose.
EXPERTS = ("privileged", "sensors")


# --------------------------------------------------------------------------------------------
# Settings and the per-attempt draw
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GenSettings:
    """Everything besides (seed, N, scenes, split) that changes the samples.

    Defaults are paper-faithful: 640 x 480 D455 frames, starts 1.5-4 m from the dock mouth
    within +-60 deg of its axis. The heading range (+-30 deg from facing the dock) keeps the
    dock inside the colour camera's 90 deg field of view, since the first frame must show it
    for an image-conditioned policy (the paper's "arbitrary" start means position; it gives
    no numbers). Tests shrink the frame and the start distance.
    """

    width: int = 640
    height: int = 480
    distance_m: tuple[float, float] = (1.5, 4.0)
    bearing_deg: tuple[float, float] = (-60.0, 60.0)
    heading_deg: tuple[float, float] = (-30.0, 30.0)
    clutter: tuple[int, int] = (0, 6)  # inclusive range of clutter objects per scene
    timeout_s: float = 60.0  # sim time per episode before it counts as a timeout
    p_shadows: float = 0.5
    sensor_noise: bool = True  # randomise the D455 imperfections per sample
    num_points: int = DEFAULT_NUM_POINTS
    # The LiDAR only feeds the expert's DWA here (its clouds are not part of a sample): a
    # sparser cloud of the same pattern, still ~2,000 points a frame in the DWA's height band.
    lidar_points_per_s: float = 50_000.0
    # privileged: ground-truth pose + scene obstacle outlines for the controller (no LiDAR, no
    # EKF); sensors: the full sensor stack. docs/dataset_format.md has the comparison.
    expert: str = "privileged"
    max_attempts: int = 12  # per sample, before it is given up (reported, not written)
    # An attempt whose robot has stayed within stall_move_m and stall_turn_deg of one pose for
    # stall_window_s after docking start is ended as "stalled" (0 disables; see StallWatch).
    stall_window_s: float = 8.0
    stall_move_m: float = 0.03
    stall_turn_deg: float = 3.0
    chunk_size: int = 16  # samples per shard
    rgb_codec: str = "png"
    require_success: bool = True  # False keeps failed episodes as samples (meta.success False; debugging)

    def __post_init__(self) -> None:
        def rng_ok(name: str, lo_min: float, hi_max: float) -> None:
            v = getattr(self, name)
            if len(v) != 2 or not (lo_min <= v[0] <= v[1] <= hi_max):
                raise ValueError(
                    f"GenSettings.{name}: expected [lo, hi] within [{lo_min}, {hi_max}], got {v!r}"
                )

        rng_ok("distance_m", 0.05, 50.0)
        rng_ok("bearing_deg", -180.0, 180.0)
        rng_ok("heading_deg", -180.0, 180.0)
        rng_ok("clutter", 0, 50)
        for name, lo in (
            ("width", 8),
            ("height", 8),
            ("num_points", 2),
            ("max_attempts", 1),
            ("chunk_size", 1),
        ):
            if int(getattr(self, name)) < lo:
                raise ValueError(f"GenSettings.{name}: must be >= {lo}, got {getattr(self, name)!r}")
        if not self.timeout_s > START_DELAY_S:
            raise ValueError(f"GenSettings.timeout_s: must exceed {START_DELAY_S} s, got {self.timeout_s}")
        if not self.stall_window_s >= 0.0:
            raise ValueError(
                f"GenSettings.stall_window_s: must be >= 0 (0 disables), got {self.stall_window_s}"
            )
        for name in ("stall_move_m", "stall_turn_deg"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"GenSettings.{name}: must be > 0, got {getattr(self, name)!r}")
        if self.expert not in EXPERTS:
            raise ValueError(f"GenSettings.expert: expected one of {EXPERTS}, got {self.expert!r}")
        if not 0.0 <= self.p_shadows <= 1.0:
            raise ValueError(f"GenSettings.p_shadows: must be in [0, 1], got {self.p_shadows}")

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> GenSettings:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ValueError(f"generate: unknown setting(s) {unknown}; expected some of {sorted(names)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class AttemptPlan:
    """What attempt ``attempt`` of sample ``sample_id`` runs: a pure function of (seed, id, attempt)."""

    sample_id: int
    attempt: int
    scene: str
    episode_seed: int  # scene build, start pose, sensor and node seeds all derive from it
    clutter: int
    d455: dict[str, Any]

    def scenario_dict(self, s: GenSettings) -> dict[str, Any]:
        return {
            "name": f"dataset_{self.sample_id}_{self.attempt}",
            "seed": self.episode_seed,
            "episodes": 1,
            "mode": "lockstep",
            "world": {
                "scene": self.scene,
                "randomize": {"textures": True, "lighting": True, "clutter": self.clutter},
            },
            "robot": {
                "start": {
                    "distance_m": list(s.distance_m),
                    "bearing_deg": list(s.bearing_deg),
                    "heading_deg": list(s.heading_deg),
                }
            },
            "policy": "expert",
            "sensors": {"lidar": {"points_per_s": float(s.lidar_points_per_s)}},
            "faults": [],
            "pass": {"timeout_s": float(s.timeout_s)},
        }

    def scenario(self, s: GenSettings):
        import yaml

        from cosim.scenario import parse_scenario

        return parse_scenario(yaml.safe_dump(self.scenario_dict(s)), f"<dataset sample {self.sample_id}>")


def plan_attempt(seed: int, sample_id: int, attempt: int, scenes: list[str], s: GenSettings) -> AttemptPlan:
    """The draw of one attempt. Scenes are taken round-robin by id (balanced counts), the rest at random."""
    from cosim.sim.sensors.d455 import sample_render_quality

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(sample_id), int(attempt)]))
    scene = scenes[(sample_id + attempt) % len(scenes)]
    episode_seed = int(rng.integers(0, 2**31 - 1))
    clutter = int(rng.integers(s.clutter[0], s.clutter[1] + 1))
    q = sample_render_quality(rng, s.p_shadows)
    d455: dict[str, Any] = {
        "width": int(s.width),
        "height": int(s.height),
        # One frame, on the docking-start tick: the one the sample takes (FrameTap). At the
        # default 15 Hz six frames were rendered and one used.
        "color_rate_hz": 1.0 / START_DELAY_S,
        "depth_rate_hz": 1.0 / START_DELAY_S,
        "first_frame_after_s": START_DELAY_S,
        "quality": {"shadows": q.shadows, "shadow_size": q.shadow_size},
    }
    if s.sensor_noise:
        # Ranges around the D455 model's defaults (cosim/sim/sensors/d455.py): exposure and white
        # balance of an auto-exposing colour imager, stereo matching noise and IR dropout.
        d455["imperfections"] = {
            "exposure_gain": round(float(rng.uniform(0.75, 1.25)), 4),
            "color_gains": [round(float(g), 4) for g in rng.uniform(0.92, 1.08, 3)],
            "shot_noise": round(float(rng.uniform(0.1, 0.5)), 4),
            "read_noise": round(float(rng.uniform(0.5, 3.0)), 4),
            "depth_sigma_px": round(float(rng.uniform(0.05, 0.15)), 4),
            "ir_dropout_rate": round(float(rng.uniform(0.0, 0.006)), 5),
        }
    else:
        d455["imperfections"] = {"enabled": False}
    return AttemptPlan(sample_id, attempt, scene, episode_seed, clutter, d455)


# --------------------------------------------------------------------------------------------
# One episode -> one sample
# --------------------------------------------------------------------------------------------


class FrameTap:
    """Picks the start frame out of a stream of (key, CDR payload) pairs.

    Works on the in-memory bus (in publish order) and on a recording of a multi-process run
    (arrival order): frames are chosen by stamp, the newest colour/depth pair whose stamp is
    not later than the world state of the ``dock/start`` tick (``t_start + TICK_DT_S``).
    """

    def __init__(self, namespace: str = "scout"):
        self.keys = {
            "color": resolve_key("camera/color/image_raw", namespace),
            "depth": resolve_key("camera/aligned_depth_to_color/image_raw", namespace),
            "info": resolve_key("camera/color/camera_info", namespace),
            "start": resolve_key("dock/start", namespace),
            "episode": resolve_key("/sim/episode", namespace),
            "state": resolve_key("/sim/state", namespace),
        }
        self._kind = {v: k for k, v in self.keys.items()}
        self.t_start: float | None = None
        self.frames: dict[str, dict[float, Any]] = {"color": {}, "depth": {}, "info": {}}
        #: The episode's ``sim/episode`` begin description (scene, seed, randomize, t0) and the raw
        #: ``sim/state`` payloads by stamp: what the camera rendered the start frame from, i.e. the
        #: sample's render recipe (:mod:`cosim.dataset.recipes`).
        self.episode: dict[str, Any] | None = None
        self.states: dict[float, bytes] = {}

    @property
    def cutoff(self) -> float | None:
        return None if self.t_start is None else self.t_start + TICK_DT_S + 1e-6

    def feed(self, key: str, payload: bytes) -> None:
        kind = self._kind.get(key)
        if kind is None:
            return
        if kind == "start":
            cmd = msgs.decode(payload, msgs.DOCK_COMMAND)
            if cmd.command == "start" and self.t_start is None:
                self.t_start = msgs.stamp_s(cmd.header)
            return
        if kind == "episode":
            ep = msgs.decode(payload, msgs.EPISODE_CONTROL)
            if ep.command == "begin" and self.episode is None:
                self.episode = json.loads(ep.config_json)
            return
        if self.cutoff is not None and self.complete:
            return
        if kind == "state":
            t = msgs.stamp_s(msgs.decode(payload, msgs.SIM_STATE).header)
            if self.cutoff is None or t <= self.cutoff:
                self.states[t] = bytes(payload)
                while len(self.states) > 8:  # the frame is rendered from one of the newest few
                    del self.states[min(self.states)]
            return
        msg = msgs.decode(payload, msgs.CAMERA_INFO if kind == "info" else msgs.IMAGE)
        t = msgs.stamp_s(msg.header)
        if self.cutoff is not None and t > self.cutoff:
            return
        store = self.frames[kind]
        store[t] = msg
        if self.cutoff is None and len(store) > 8:  # before the start request: keep the newest few
            del store[min(store)]

    @property
    def complete(self) -> bool:
        return self.select() is not None

    def select(self) -> tuple[Any, Any, Any, float] | None:
        """(colour, depth, camera_info, stamp) of the start frame, or None if not seen yet."""
        if self.cutoff is None:
            return None
        both = [t for t in self.frames["color"] if t in self.frames["depth"] and t <= self.cutoff]
        if not both:
            return None
        t = max(both)
        info = self.frames["info"].get(t)
        if info is None:
            return None
        return self.frames["color"][t], self.frames["depth"][t], info, t


def render_recipe_of(tap: FrameTap, t_frame: float) -> dict[str, Any] | None:
    """What the camera rendered the start frame from, as JSON: the ``sim/episode`` begin
    description and the ``sim/state`` of the frame's stamp (qpos, mocap poses, the look values:
    lights and fault geometry). Floats keep every bit (JSON writes them round-trip exact), so
    :func:`cosim.dataset.recipes.render_start_frame` reproduces the frame. None if either was not
    on the bus (an episode recorded without the simulator's topics)."""
    payload = tap.states.get(t_frame)
    if tap.episode is None or payload is None:
        return None
    st = msgs.decode(payload, msgs.SIM_STATE)
    return {
        "episode": tap.episode,
        "state": {
            "stamp_s": t_frame,
            "tick": int(st.tick),
            "episode": int(st.episode),
            "qpos": np.asarray(st.qpos, dtype=np.float64).tolist(),
            "mocap_pos": np.asarray(st.mocap_pos, dtype=np.float64).tolist(),
            "mocap_quat": np.asarray(st.mocap_quat, dtype=np.float64).tolist(),
            "look_keys": list(st.look_keys),
            "look_sizes": [int(v) for v in st.look_sizes],
            "look_values": np.asarray(st.look_values, dtype=np.float64).tolist(),
        },
    }


def start_frame_map(
    build: Any, start: tuple[float, float, float], resolution: float = MAP_RESOLUTION_M
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy (1 = occupied) on a grid aligned with the start ``base_link`` frame.

    Rasterised from the scene's footprints (clutter and dock housing) and room rectangle at each
    cell centre, not resampled from a world-aligned grid, so nothing is lost to interpolation.
    Rows are y, columns x; returns ``(grid, origin_xy)`` with origin the corner of cell (0, 0).
    """
    xmin, ymin, xmax, ymax = build.room
    corners = [(x, y, 0.0) for x in (xmin, xmax) for y in (ymin, ymax)]
    loc = np.array([se2_relative(start, p)[:2] for p in corners])
    lo = np.floor((loc.min(axis=0) - MAP_BORDER_M) / resolution) * resolution
    hi = loc.max(axis=0) + MAP_BORDER_M
    nx, ny = (np.ceil((hi - lo) / resolution)).astype(int)
    px = lo[0] + (np.arange(nx) + 0.5) * resolution
    py = lo[1] + (np.arange(ny) + 0.5) * resolution
    gx, gy = np.meshgrid(px, py)
    c, s = math.cos(start[2]), math.sin(start[2])
    wx = start[0] + c * gx - s * gy
    wy = start[1] + s * gx + c * gy
    pts = np.stack([wx, wy], axis=-1)
    occ = (wx < xmin) | (wx > xmax) | (wy < ymin) | (wy > ymax)
    for fp in build.obstacles:
        occ |= fp.contains(pts)
    return occ.astype(np.uint8), lo.astype(np.float64)


def trim_trajectory(poses: np.ndarray, tol_m: float = 1e-3, tol_rad: float = 2e-3) -> np.ndarray:
    """Drop the stationary tail (the world's settle time after docked) but keep the final pose once."""
    n = len(poses)
    while (
        n > 1
        and np.hypot(*(poses[n - 1, :2] - poses[n - 2, :2])) < tol_m
        and abs(wrap_angle_exact(poses[n - 1, 2] - poses[n - 2, 2])) < tol_rad
    ):
        n -= 1
    return poses[:n]


def build_sample(
    result: dict[str, Any],
    tap: FrameTap,
    build: Any,
    T_base_camera: np.ndarray,
    plan: AttemptPlan,
    s: GenSettings,
    seed: int,
) -> Sample:
    """Turn a finished episode (world result dict, tapped start frame, scene) into a validated Sample."""
    frames = tap.select()
    if frames is None:
        raise ValueError(f"sample {plan.sample_id}: no colour/depth frame at docking start was seen")
    color, depth, info, t_frame = frames
    t_state = tap.t_start + TICK_DT_S  # stamp of the world state after the dock/start tick
    tr = result["trace"]
    t = np.asarray(tr["t"], dtype=np.float64)
    gt = np.asarray(tr["gt"], dtype=np.float64).reshape(-1, 3)
    k0 = int(np.searchsorted(t, START_DELAY_S - 1e-6))
    if k0 >= len(gt):
        raise ValueError(
            f"sample {plan.sample_id}: episode trace ends before docking start ({len(gt)} points)"
        )
    start = tuple(gt[k0])
    rel = trim_trajectory(np.array([se2_relative(start, tuple(p)) for p in gt[k0:]]))
    traj_xy, traj_yaw = rel[:, :2].astype(np.float32), rel[:, 2].astype(np.float32)
    path_xy, path_yaw = resample_path(traj_xy, traj_yaw, s.num_points)
    occ, origin = start_frame_map(build, start)
    dx, dy, dyaw = build.dock_pose
    vx, vy = start[0] - dx, start[1] - dy
    bearing = wrap_angle_exact(math.atan2(vy, vx) - dyaw)
    heading = wrap_angle_exact(start[2] - math.atan2(-vy, -vx))
    docked = se2_relative(start, build.docked_pose())
    meta = {
        "scene": plan.scene,
        "seed": int(seed),
        "sample_id": plan.sample_id,
        "attempt": plan.attempt,
        "episode_seed": plan.episode_seed,
        "clutter": plan.clutter,
        "d455": plan.d455,
        "start": {
            "distance_m": math.hypot(vx, vy),
            "bearing_deg": math.degrees(bearing),
            "heading_deg": math.degrees(heading),
        },
        "start_pose_world": [float(v) for v in start],
        "dock_pose_world": [float(v) for v in build.dock_pose],
        "dock_pose_start_frame": list(se2_relative(start, build.dock_pose)),
        "docked_pose_start_frame": list(docked),
        "success": bool(result["success"]),
        "failure": result.get("failure"),
        "duration_s": (len(traj_xy) - 1) / TRAJ_RATE_HZ,
        "episode_sim_time_s": float(result["sim_time_s"]),
        "final_position_error_m": float(result["final_position_error_m"]),
        "final_heading_error_deg": float(result["final_heading_error_deg"]),
        "frame_time_offset_s": round(float(t_frame - t_state), 6),
        "source": GENERATOR,
        "render": render_recipe_of(tap, t_frame),
    }
    return Sample(
        rgb=np.array(msgs.image_to_array(color), dtype=np.uint8),
        depth=np.array(msgs.image_to_array(depth), dtype=np.uint16),
        K=np.asarray(info.k, dtype=np.float64).reshape(3, 3),
        D=np.resize(np.asarray(info.d, dtype=np.float64), 5) if len(info.d) else np.zeros(5),
        depth_scale=1000.0,  # 16UC1 millimetres, as realsense-ros publishes aligned depth
        T_base_camera=np.asarray(T_base_camera, dtype=np.float64),
        traj_xy=traj_xy,
        traj_yaw=traj_yaw,
        traj_rate_hz=TRAJ_RATE_HZ,
        path_xy=path_xy,
        path_yaw=path_yaw,
        obstacle_map=occ,
        map_resolution_m=MAP_RESOLUTION_M,
        map_origin_xy=origin,
        meta=meta,
    ).validate(plan.sample_id)


_T_BC: np.ndarray | None = None


def _camera_extrinsic() -> np.ndarray:
    global _T_BC  # per-process cache of a constant (the simulated mount), not random state
    if _T_BC is None:
        from cosim.run.graph import camera_extrinsic

        _T_BC = np.asarray(camera_extrinsic(), dtype=np.float64)
    return _T_BC


class StallWatch:
    """Says when a robot has stopped making headway: every pose of the last ``window_s`` lies
    within ``move_m`` and ``turn_rad`` of the current one.

    Why: an expert that creeps against clutter it cannot pass (the DWA's admissible arcs shrink
    to zero speed) runs to the episode timeout, 60 s of simulation for a rejected attempt, three
    times a typical successful one. Nothing moves in a dataset scene, so such an attempt does not
    recover; its slowest legitimate motions (the 0.04 m/s final creep, in-place turns) leave the
    window's bounds within a second. Poses are sampled every ``period_s``.
    """

    def __init__(self, window_s: float, move_m: float, turn_rad: float, period_s: float = 0.5):
        self.window_s, self.move_m, self.turn_rad, self.period_s = window_s, move_m, turn_rad, period_s
        self._poses: list[tuple[float, float, float, float]] = []  # (t, x, y, yaw), oldest first

    def due(self, t: float) -> bool:
        """Whether :meth:`update` would take a pose at ``t`` (callers skip computing it otherwise)."""
        return not self._poses or t - self._poses[-1][0] >= self.period_s - 1e-9

    def update(self, t: float, x: float, y: float, yaw: float) -> bool:
        """Feed the pose at time ``t``; True once the robot has been stalled for the window."""
        if not self.due(t):
            return False
        self._poses.append((t, x, y, yaw))
        while len(self._poses) > 1 and t - self._poses[1][0] >= self.window_s - 1e-9:
            self._poses.pop(0)
        if t - self._poses[0][0] < self.window_s - 1e-9:
            return False
        return all(
            math.hypot(px - x, py - y) <= self.move_m and abs(wrap_angle_exact(pyaw - yaw)) <= self.turn_rad
            for _, px, py, pyaw in self._poses
        )


def run_attempt(
    plan: AttemptPlan, s: GenSettings, seed: int, step_times: dict[str, float] | None = None
) -> tuple[Sample | None, str | None]:
    """Run one expert episode in-process; return (sample, None) or (None, failure reason).

    ``step_times`` (profiling): per-node wall seconds (:func:`cosim.run.graph.run_in_process`) and
    ``writing`` (building the sample).
    """
    from bridge.transport import LocalBus
    from cosim.run.graph import run_in_process

    scenario = plan.scenario(s)
    bus = LocalBus()
    tap = FrameTap(scenario.robot.namespace)
    bus.tap.append(lambda key, payload, tag: tap.feed(key, payload))
    state: dict[str, Any] = {"build": None}
    stall = (
        StallWatch(s.stall_window_s, s.stall_move_m, math.radians(s.stall_turn_deg))
        if s.stall_window_s > 0
        else None
    )

    def on_tick(master, world) -> None:
        if state["build"] is None and world.world is not None:
            state["build"] = world.world.build
        if (
            stall is not None
            and world.started
            and world.end_at is None
            and world.world is not None
            and stall.due(master.now)
        ):  # ground truth only every stall.period_s, not every tick
            gt = world.world.ground_truth()
            if stall.update(master.now, gt.x, gt.y, gt.yaw):
                world.end_episode_early(master.now, "stalled")
        parts = master.barrier.participants
        if tap.complete and tap.cutoff is not None and master.now > tap.cutoff + TICK_DT_S:
            cams = [rt for rt in parts if rt.node.name == "camera"]
            for rt in cams:  # start frame captured: nobody else reads the camera, stop rendering
                parts.remove(rt)
                rt.shutdown()
            if privileged:  # no sensor process is left to read the render state
                world.publish_sim_state = False

    privileged = s.expert == "privileged"
    extra: dict[str, Any] = {}
    if privileged:
        from cosim.dataset.privileged_expert import PrivilegedControllerNode

        extra = {"with_lidar": False, "controller_factory": PrivilegedControllerNode}
    try:
        (result,) = run_in_process(
            scenario, camera=plan.d455, bus=bus, on_tick=on_tick, step_times=step_times, **extra
        )
    except ValueError as err:
        if "sample_start" in str(err):  # no free, reachable start pose in this scene draw
            return None, "no_start_pose"
        raise
    if not result["success"] and s.require_success:
        return None, str(result.get("failure") or "not_docked")
    if tap.select() is None:
        return None, "no_start_frame"
    with timed(step_times, "writing"):
        return build_sample(result, tap, state["build"], _camera_extrinsic(), plan, s, seed), None


def sample_from_messages(
    result: dict[str, Any],
    messages: Iterable[tuple[str, bytes]],
    plan: AttemptPlan,
    s: GenSettings,
    seed: int,
    namespace: str = "scout",
) -> Sample:
    """The sample of an episode that ran elsewhere (e.g. as processes over Zenoh, recorded to MCAP).

    ``messages`` are (key, CDR payload) pairs of the camera and ``dock/start`` topics; the scene is
    rebuilt from the plan (scene builds are deterministic). Same code path as in-process generation.
    """
    from cosim.sim.world_process import build_world

    tap = FrameTap(namespace)
    for key, payload in messages:
        tap.feed(key, payload)
    scd = plan.scenario_dict(s)
    build = build_world(plan.scene, plan.episode_seed, scd["world"]["randomize"]).build
    return build_sample(result, tap, build, _camera_extrinsic(), plan, s, seed)


# --------------------------------------------------------------------------------------------
# Workers
# --------------------------------------------------------------------------------------------


def _run_samples(
    out: Path,
    ids: Iterable[int],
    cfg: dict[str, Any],
    tag: str,
    report: Callable[[dict[str, Any]], None],
    step_times: dict[str, float] | None = None,
) -> None:
    """Generate and write the given sample ids (the body of every worker, local or Ray)."""
    s = GenSettings.from_kwargs(cfg["settings"])
    seed, scenes, n, split = cfg["seed"], cfg["scenes"], cfg["samples"], cfg["split"]
    writer = ShardWriter(out, tag=tag, chunk_size=s.chunk_size, rgb_codec=s.rgb_codec)
    try:
        for i in ids:
            rejected: list[dict[str, Any]] = []
            t0 = time.perf_counter()
            for a in range(s.max_attempts):
                plan = plan_attempt(seed, i, a, scenes, s)
                sample, failure = run_attempt(plan, s, seed, step_times)
                if sample is not None:
                    sample.meta["rejected_attempts"] = rejected
                    with timed(step_times, "writing"):
                        writer.add(i, sample, split_of(i, n, split))
                    report(
                        {
                            "event": "sample",
                            "id": i,
                            "scene": plan.scene,
                            "attempts": a + 1,
                            "wall_s": time.perf_counter() - t0,
                        }
                    )
                    break
                rejected.append({"attempt": a, "scene": plan.scene, "failure": failure})
                report({"event": "rejected", "id": i, "scene": plan.scene, "failure": failure})
            else:
                report({"event": "gave_up", "id": i, "rejected": rejected})
    finally:
        with timed(step_times, "writing"):
            writer.close()


def generate_ids(out: str, ids: list[int], cfg: dict[str, Any], tag: str) -> list[dict[str, Any]]:
    """Generate ``ids`` into ``out`` and return the events: the task a Ray remote wraps."""
    tune_malloc()  # a Ray worker process runs many episodes (see bridge.malloc)
    events: list[dict[str, Any]] = []
    _run_samples(Path(out), ids, cfg, tag, events.append)
    return events


def _exit_with_parent(parent: int) -> None:
    """A worker whose parent was killed (kill -9) stops instead of writing on as an orphan."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(3)


def _local_worker(out: str, tasks: Any, events: Any, cfg: dict[str, Any], tag: str, parent: int) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    tune_malloc()  # thousands of scenes per worker: see bridge.malloc
    logging.basicConfig(level=cfg.get("log_level", logging.WARNING))
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    try:
        _run_samples(Path(out), iter(tasks.get, None), cfg, tag, events.put)
    except BaseException as err:  # reported to the parent, which raises
        events.put({"event": "error", "tag": tag, "message": f"{err!r}\n{traceback.format_exc()}"})
        raise
    finally:
        events.put({"event": "worker_done", "tag": tag})


# --------------------------------------------------------------------------------------------
# generate()
# --------------------------------------------------------------------------------------------


def _check_info(out: Path, info: dict[str, Any]) -> None:
    old = read_dataset_info(out)
    if old is None or old.get("generator") != GENERATOR:
        return
    diffs = [f"{k}: {old.get(k)!r} on disk vs {info[k]!r} now" for k in info if old.get(k) != info[k]]
    if diffs:
        raise ValueError(
            f"{out}: dataset was generated with other arguments; resume needs the same "
            f"ones or a new --out ({'; '.join(diffs)})"
        )


def generate(
    out: Path,
    samples: int,
    workers: int = 1,
    seed: int = 0,
    scenes: list[str] | None = None,
    split: float = 0.8,
    progress: bool = True,
    ray_address: str | None = None,
    step_times: dict[str, float] | None = None,
    ids: range | None = None,
    **settings: Any,
) -> dict:
    """Generate (or resume) the dataset in ``out``; returns the summary (also in summary.json).

    Extra keyword arguments are :class:`GenSettings` fields (camera size, start ranges,
    timeout, chunk size ...). Rerunning the same call after an interruption produces exactly
    the missing samples; the result equals an uninterrupted run whatever ``workers``.
    ``step_times`` (profiling, one worker in this process only): where the wall time goes, per
    node and part (:func:`run_attempt`); ``cosim bench dataset`` reads it.
    ``ids`` (a step-1 range inside ``range(samples)``): make only these ids of the N-sample set,
    e.g. the eval split first or one shard per machine; sample i does not depend on which other
    ids are made, so a later run with another range (or none) completes the same dataset.
    """
    out = Path(out)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"generate: --samples must be an integer >= 1, got {samples!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"generate: --workers must be an integer >= 1, got {workers!r}")
    if step_times is not None and (workers != 1 or ray_address):
        raise ValueError("generate: step_times profiles one worker in this process (workers=1, no Ray)")
    if not 0.0 <= float(split) <= 1.0:
        raise ValueError(f"generate: --split must be in [0, 1], got {split!r}")
    scenes = list(scenes) if scenes else list(SCENES)
    bad = [sc for sc in scenes if sc not in SCENES]
    if bad:
        raise ValueError(f"generate: --scenes: unknown scene(s) {bad}; expected some of {list(SCENES)}")
    ids = _check_ids(ids, samples)
    s = GenSettings.from_kwargs(settings)
    cfg = {
        "seed": int(seed),
        "samples": samples,
        "split": float(split),
        "scenes": scenes,
        "settings": s.to_dict(),
        "log_level": logging.getLogger().level or logging.WARNING,
    }
    info = {
        "generator": GENERATOR,
        "samples": samples,
        "seed": int(seed),
        "train_fraction": float(split),
        "scenes": scenes,
        "settings": cfg["settings"],
        "traj_rate_hz": TRAJ_RATE_HZ,
    }
    out.mkdir(parents=True, exist_ok=True)
    _check_info(out, info)
    cleanup_partial(out)
    write_dataset_info(out, info)
    todo = [i for i in missing_sample_ids(out, samples) if i in ids]
    have = len(ids) - len(todo)
    log.info(
        "dataset %s: %d of %d samples (ids %d-%d) present, generating %d with %d worker(s)",
        out,
        have,
        len(ids),
        ids.start,
        ids.stop - 1,
        len(todo),
        workers,
    )
    stats = _Stats()
    t0 = time.perf_counter()
    _log_run(
        out,
        {
            "event": "start",
            "present": have,
            "todo": len(todo),
            "ids": [ids.start, ids.stop],
            "workers": workers,
            "ray": ray_address,
        },
    )
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(ids), initial=have, unit="sample", desc="dataset", dynamic_ncols=True)

    def on_event(ev: dict[str, Any]) -> None:
        stats.add(ev)
        if bar is not None and ev["event"] in ("sample", "gave_up"):
            bar.update(1)
            bar.set_postfix(rejected=stats.rejected_total, refresh=False)

    try:
        if todo and ray_address:
            _run_ray(out, todo, cfg, workers, ray_address, on_event)
        elif todo and workers == 1:
            _run_samples(out, todo, cfg, "w000", on_event, step_times)
        elif todo:
            _run_local(out, todo, cfg, workers, on_event)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    _log_run(  # gave_up: the label export tells an id given up from one not generated yet
        out,
        {
            "event": "end",
            "generated": stats.samples,
            "wall_s": round(wall, 3),
            "gave_up": sorted(stats.gave_up),
        },
    )
    summary = write_summary(
        out,
        samples,
        run={
            "generated": stats.samples,
            "wall_s": round(wall, 3),
            "samples_per_min": round(60 * stats.samples / wall, 3) if wall > 0 and stats.samples else None,
            # per worker, from inside the workers: what the rate is once they run (no start-up, no tail)
            "worker_s_per_sample": round(stats.sample_wall_s / stats.samples, 3) if stats.samples else None,
            "workers": workers,
            "ray": ray_address,
            "rejected_this_run": dict(stats.rejected),
            "gave_up": sorted(stats.gave_up),
        },
    )
    return summary


def _check_ids(ids: range | None, samples: int) -> range:
    """``ids`` as a range inside ``range(samples)`` (all of it when None); ValueError otherwise."""
    if ids is None:
        return range(samples)
    if not isinstance(ids, range) or ids.step != 1 or len(ids) == 0:
        raise ValueError(f"generate: --ids must be a non-empty START:STOP range, got {ids!r}")
    if ids.start < 0 or ids.stop > samples:
        raise ValueError(
            f"generate: --ids {ids.start}:{ids.stop} lies outside the dataset's ids 0:{samples} "
            f"(--samples {samples})"
        )
    return ids


def parse_id_range(text: str, samples: int) -> range:
    """``'START:STOP'`` of an N-sample set -> ``range(START, STOP)``; an empty START is 0, an
    empty STOP is N (``':2000'``, ``'8000:'``). ValueError naming the text when it is not two
    integers around a colon, or STOP is not above START; :func:`generate` checks the bounds."""
    start, sep, stop = text.partition(":")
    try:
        if not sep:
            raise ValueError
        lo = int(start) if start.strip() else 0
        hi = int(stop) if stop.strip() else samples
    except ValueError:
        raise ValueError(f"--ids: expected START:STOP (e.g. 8000:10000), got {text!r}") from None
    if hi <= lo:
        raise ValueError(f"--ids: STOP must be greater than START, got {text!r}")
    return range(lo, hi)


def code_commit() -> str | None:
    """The git commit of the code that runs (None outside a git checkout): a long job's runs name it."""
    import subprocess

    try:
        out = subprocess.run(
            ["git", "-C", str(Path(__file__).resolve().parent), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _log_run(out: Path, record: dict[str, Any]) -> None:
    """Append one event to ``out/runs.jsonl`` (a run killed before its end has only a start)."""
    record = {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "pid": os.getpid(), **record}
    if record["event"] == "start":
        record["commit"] = code_commit()
    with open(out / RUNS_FILE, "a") as f:
        f.write(json.dumps(record) + "\n")


class _Stats:
    def __init__(self) -> None:
        self.samples = 0
        self.sample_wall_s = 0.0  # worker wall time spent on the samples made (their attempts included)
        self.rejected: Counter[str] = Counter()
        self.gave_up: list[int] = []
        self.errors: list[str] = []

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def add(self, ev: dict[str, Any]) -> None:
        kind = ev["event"]
        if kind == "sample":
            self.samples += 1
            self.sample_wall_s += float(ev.get("wall_s", 0.0))
        elif kind == "rejected":
            self.rejected[ev["failure"]] += 1
        elif kind == "gave_up":
            self.gave_up.append(int(ev["id"]))
            log.warning("sample %d given up after %d failed expert episodes", ev["id"], len(ev["rejected"]))
        elif kind == "error":
            self.errors.append(ev["message"])


def _run_local(
    out: Path, todo: list[int], cfg: dict[str, Any], workers: int, on_event: Callable[[dict[str, Any]], None]
) -> None:
    """Worker processes pull ids from one queue (load balance); content does not depend on who runs what."""
    ctx = mp.get_context("spawn")
    tasks, events = ctx.Queue(), ctx.Queue()
    for i in todo:
        tasks.put(i)
    n = min(workers, len(todo))
    for _ in range(n):
        tasks.put(None)
    procs = [
        ctx.Process(
            target=_local_worker,
            args=(str(out), tasks, events, cfg, f"w{k:03d}", os.getpid()),
            name=f"dataset-w{k:03d}",
            daemon=True,
        )
        for k in range(n)
    ]
    for p in procs:
        p.start()
    done, errors = 0, []
    try:
        while done < n:
            try:
                ev = events.get(timeout=1.0)
            except Exception:  # queue.Empty: check that nobody died silently (e.g. OOM kill)
                dead = [p for p in procs if p.exitcode not in (None, 0)]
                if dead and events.empty():
                    raise RuntimeError(
                        f"dataset worker(s) died: {[(p.name, p.exitcode) for p in dead]}"
                    ) from None
                continue
            if ev["event"] == "worker_done":
                done += 1
            elif ev["event"] == "error":
                errors.append(ev["message"])
            else:
                on_event(ev)
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
    if errors:
        raise RuntimeError("dataset worker failed:\n" + errors[0])


def _run_ray(
    out: Path,
    todo: list[int],
    cfg: dict[str, Any],
    workers: int,
    address: str,
    on_event: Callable[[dict[str, Any]], None],
) -> None:
    """Same work on a Ray cluster: one task per chunk of ids, each writing its own shards."""
    from cosim.ray_session import ray_session

    with ray_session(address, workers, "generate") as ray:
        remote = ray.remote(num_cpus=1)(generate_ids)
        chunk = max(1, int(cfg["settings"]["chunk_size"]))
        pending = [
            remote.remote(str(out), todo[k : k + chunk], cfg, f"r{k:06d}") for k in range(0, len(todo), chunk)
        ]
        log.info("ray: %d task(s) on %s (%s)", len(pending), address, workers)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ev in ray.get(ready[0]):
                on_event(ev)


# --------------------------------------------------------------------------------------------
# Summary, plots, contact sheet
# --------------------------------------------------------------------------------------------


def write_summary(out: Path, samples: int, run: dict[str, Any] | None = None) -> dict[str, Any]:
    """Counts per scene and split, failures by reason, plots; from the shards (resume-proof)."""
    out = Path(out)
    index = build_index(out)
    reader = DatasetReader(out, index)
    metas, trajs = [], []
    for sid in index.ids():
        f = reader.fields(sid, ["meta", "traj_xy", "traj_yaw"])
        metas.append(f["meta"])
        trajs.append((f["traj_xy"], f["traj_yaw"]))
    failures: Counter[str] = Counter()
    for m in metas:
        for r in m.get("rejected_attempts", []):
            failures[str(r["failure"])] += 1
    lengths = [float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))) for xy, _ in trajs]
    summary = {
        "root": str(out),
        "samples_expected": samples,
        "samples_present": len(index),
        "missing": [i for i in range(samples) if i not in index],
        "per_scene": dict(sorted(Counter(m["scene"] for m in metas).items())),
        "per_split": dict(sorted(Counter(e["split"] for e in index.entries).items())),
        "expert_failures_by_reason": dict(sorted(failures.items())),
        "expert_attempts": len(metas) + sum(failures.values()),
        "expert_success_rate": (
            sum(bool(m.get("success")) for m in metas) / (len(metas) + sum(failures.values()))
        )
        if metas
        else None,
        "trajectory_length_m": _stats(lengths),
        "duration_s": _stats([m["duration_s"] for m in metas]),
        "traj_rate_hz": TRAJ_RATE_HZ,
        "plots": {},
        "run": run or {},
    }
    if metas:
        summary["plots"] = _plots(out, metas, trajs, lengths, reader, index.ids())
    from learning.data import atomic_write_bytes

    atomic_write_bytes(out / SUMMARY_FILE, json.dumps(summary, indent=2).encode())
    reader.close()
    return summary


def _stats(v: list[float]) -> dict[str, float] | None:
    if not v:
        return None
    a = np.asarray(v, dtype=np.float64)
    return {
        "min": float(a.min()),
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "max": float(a.max()),
    }


def _plots(
    out: Path, metas: list[dict], trajs: list, lengths: list[float], reader: DatasetReader, ids: list[int]
) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    # start-pose coverage: polar scatter of (bearing, distance) coloured by heading
    fig = plt.figure(figsize=(5.5, 5))
    ax = fig.add_subplot(projection="polar")
    b = np.radians([m["start"]["bearing_deg"] for m in metas])
    d = [m["start"]["distance_m"] for m in metas]
    h = [m["start"]["heading_deg"] for m in metas]
    sc = ax.scatter(b, d, c=h, cmap="twilight_shifted", vmin=-180, vmax=180, s=12)
    ax.set_theta_zero_location("N")
    ax.set_title("start poses seen from the dock (bearing, distance m)")
    fig.colorbar(sc, ax=ax, label="heading deg (0 = facing the dock)", shrink=0.7)
    files["coverage"] = "coverage.png"
    fig.savefig(out / files["coverage"], dpi=100)
    plt.close(fig)
    # trajectory-length histogram
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.hist(lengths, bins=min(30, max(5, len(lengths) // 4)))
    ax.set_xlabel("executed trajectory length (m)")
    ax.set_ylabel("samples")
    fig.tight_layout()
    files["trajectory_lengths"] = "trajectory_lengths.png"
    fig.savefig(out / files["trajectory_lengths"], dpi=100)
    plt.close(fig)
    files["contact_sheet"] = "contact_sheet.png"
    contact_sheet(reader, ids[:24], out / files["contact_sheet"])
    return files


def contact_sheet(
    reader: DatasetReader, ids: list[int], path: Path, cols: int = 6, cell_w: int = 240
) -> Path:
    """Grid of start RGB frames, each with its trajectory and obstacle map drawn in a top-down inset."""
    import cv2

    tiles = []
    for sid in ids:
        smp = reader.sample(sid)
        h, w = smp.rgb.shape[:2]
        tile = cv2.resize(cv2.cvtColor(smp.rgb, cv2.COLOR_RGB2BGR), (cell_w, int(round(cell_w * h / w))))
        inset = _inset(smp, size=tile.shape[0] // 2)
        tile[: inset.shape[0], tile.shape[1] - inset.shape[1] :] = inset
        label = f"{sid} {smp.meta.get('scene', '')}"
        cv2.putText(
            tile,
            label,
            (3, tile.shape[0] - 5),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        tiles.append(tile)
    cols = max(1, min(cols, len(tiles)))
    th = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, th - t.shape[0], 0, 0, cv2.BORDER_CONSTANT) for t in tiles]
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[r : r + cols]) for r in range(0, len(tiles), cols)]
    cv2.imwrite(str(path), np.vstack(rows))
    return path


def _inset(smp: Sample, size: int) -> np.ndarray:
    """Top-down view in the start frame (x up the image, y to the left), obstacle map and path."""
    import cv2

    pts = np.vstack([smp.traj_xy, [[0, 0]], [smp.meta.get("dock_pose_start_frame", [0.0, 0.0])[:2]]])
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    half = max(1.5, float(np.max(pts.max(axis=0) - pts.min(axis=0))) / 2 + 0.6)
    scale = size / (2 * half)

    def px(xy: np.ndarray) -> np.ndarray:  # start frame -> inset pixels (x forward = up)
        u = size / 2 - (xy[..., 1] - centre[1]) * scale
        v = size / 2 - (xy[..., 0] - centre[0]) * scale
        return np.stack([u, v], -1)

    img = np.full((size, size, 3), 40, np.uint8)
    rows, cols = np.nonzero(smp.obstacle_map)
    if len(rows):
        cells = smp.map_origin_xy + (np.stack([cols, rows], 1) + 0.5) * smp.map_resolution_m
        p = np.round(px(cells)).astype(int)
        ok = (p[:, 0] >= 0) & (p[:, 0] < size) & (p[:, 1] >= 0) & (p[:, 1] < size)
        img[p[ok, 1], p[ok, 0]] = (120, 120, 120)
    line = np.round(px(smp.traj_xy.astype(np.float64))).astype(np.int32)
    cv2.polylines(img, [line.reshape(-1, 1, 2)], False, (0, 220, 255), 1, cv2.LINE_AA)
    for q in np.round(px(smp.path_xy.astype(np.float64))).astype(int):
        cv2.circle(img, tuple(int(v) for v in q), 1, (0, 255, 0), -1)
    cv2.circle(img, tuple(int(v) for v in np.round(px(np.zeros(2)))), 3, (255, 80, 80), -1)
    cv2.rectangle(img, (0, 0), (size - 1, size - 1), (255, 255, 255), 1)
    return img
