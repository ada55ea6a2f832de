"""Fault injectors of the co-simulation: seeded, composable, restorable.

No transport here. The world process calls :meth:`WorldFaults.apply` every tick after stepping
the physics, the sensor processes call :meth:`SensorFaults.apply` every tick before rendering or
casting; both return the :class:`FaultEvent` records of what started or ended, which the world
process publishes as ``cosim_msgs/msg/Event`` (recorded in MCAP, marked in the report plots).
``link`` faults live in ``bridge/link.py`` and ``node`` kills in the launcher; both are ignored here.

Rules every injector keeps, and why:

* **Start and end.** A fault acts while ``at_s <= t < at_s + duration_s`` (``Fault.active``),
  compared with a tolerance of ``TIME_EPS_S`` so that tick times summed in floating point
  (``0.1 + 0.2``) do not shift a fault by a whole tick.
  A fault that starts and ends between two ticks gives both events in one call and never acts.
* **Exact restore.** When the first fault on a target (a light array, a corruptor, the odometry
  error) starts, the target's current values are snapshotted; while faults are active the target
  is recomputed from that snapshot and the set of active faults (never incrementally, so no
  rounding builds up); when the last one ends the snapshot is written back bit for bit. The two
  exceptions are quantities that integrate over time: the IMU biases random-walk inside
  ``ImuModel``, so a bias fault adds its offset and takes it off again (exact up to the rounding
  of one addition and one subtraction), and odometry random-walk drift is an accumulated error
  that stays after the fault ends, as a real odometry error does.
* **Composition.** Several faults of one kind active at the same time compose: scales and
  gains multiply, biases and offsets add, probabilities combine as independent events
  (``p = 1 - prod(1 - p_i)``), range limits take the most restrictive value, on/off switches
  are "off if any fault says off", and settings that cannot compose (a light direction, an
  ambient level) are taken from the fault that started last (file order breaks ties).
* **Determinism.** Every random choice comes from the generator passed in; each fault gets its
  own child generator (``rng.spawn``, in file order), so adding or removing one fault never
  shifts the random stream of another.

Where each effect is applied:

* ``odometry``: wheel scale errors, yaw-rate bias and slip bursts through
  ``World.set_odometry_error`` (the world's own encoder integration, so the odometry twist sees
  them too); random-walk drift of x, y and yaw as an error transform on top of the world's
  odometry, see :meth:`WorldFaults.odometry` (the world has no hook for it).
* ``pose_drift``: an offset of the odometry origin, also in :meth:`WorldFaults.odometry`.
* ``lighting``: intensity, colour, night, flicker on ``model.light_diffuse`` / ``light_active``
  (carried by ``World.render_state``) and on the headlight (``model.vis.headlight``, MuJoCo's
  stand-in for light scattered around the room, so dimming the lights dims it too); direction on
  ``model.light_dir``. ``World.render_state`` does not carry the headlight or light direction yet:
  the world node merges :func:`render_state_extra` into the render state and the sensor process
  applies it with :func:`apply_render_state_extra` (see there). The infrared tint is a property of the
  colour imager (near-IR leaking through its red and blue filters), so it is applied in the
  camera process by :class:`SensorFaults` as the ``ColorCast`` corruptor's ``purple`` strength,
  not as a light colour (a purple light would tint every surface evenly, which is not what the
  paper's images show).
* ``obstacle`` / ``occlusion``: the scene's pre-allocated mocap bodies ``obstacle_0..3`` and
  ``occluder_0`` (pose in ``data.mocap_*``, size and shape in ``model.geom_*``).
* ``camera`` / ``depth`` / ``lidar`` / ``imu``: the sensors' corruptors and configs.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from bridge.geometry import se2_compose, wrap_angle_atan2
from cosim.scenario import (
    CameraFault,
    DepthFault,
    Fault,
    ImuFault,
    LidarFault,
    LightingFault,
    ObstacleFault,
    OcclusionFault,
    OdometryFault,
    PoseDriftFault,
)
from cosim.sim.scenes import DOCK_HALF_WIDTH
from cosim.sim.world import Odometry, World

log = logging.getLogger(__name__)

__all__ = [
    "FaultEvent",
    "WorldFaults",
    "SensorFaults",
    "WORLD_KINDS",
    "SENSOR_KINDS",
    "render_state_extra",
    "apply_render_state_extra",
]

WORLD_KINDS = ("odometry", "pose_drift", "lighting", "obstacle", "occlusion")
SENSOR_KINDS = ("camera", "depth", "lidar", "imu")

#: Slip bursts: the odometry counts ``1 / (1 - fraction)`` of the realised motion; the fraction is
#: capped so that ``slip_fraction: 1`` (wheels spin, robot stands) stays finite (20x).
MAX_SLIP_FRACTION = 0.95
#: Night: daylight (directional lights) off, lamps (spot lights) and the headlight dimmed.
NIGHT_LAMP_FACTOR = 0.35
NIGHT_AMBIENT_FACTOR = 0.15
NIGHT_HEADLIGHT_DIFFUSE_FACTOR = 0.3
#: Sim times this close count as equal: ``0.1 + 0.2`` must end a fault set for 0.3 s.
TIME_EPS_S = 1e-9
#: Occluder thickness along the line of sight (m).
OCCLUDER_THICKNESS_M = 0.04


@dataclass(frozen=True)
class FaultEvent:
    """One fault starting or ending at sim time ``t_s``, for the recorder and the report plot.

    ``detail`` holds plain JSON values: the fault's index in ``Scenario.faults`` (``index``), its
    file line, its parameters and what was actually done (e.g. where an obstacle was placed).
    The world and a sensor process may both report a ``lighting`` fault (the world its lights,
    the camera its infrared tint): ``(detail["index"], phase)`` identifies the fault.
    """

    t_s: float
    kind: str
    phase: str  # "start" | "end"
    detail: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.phase not in ("start", "end"):
            raise ValueError(f"FaultEvent: phase must be 'start' or 'end', got {self.phase!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"t_s": float(self.t_s), "kind": self.kind, "phase": self.phase, "detail": _plain(self.detail)}


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


def _se2_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Pose composition a * b of planar poses (x, y, yaw), yaw wrapped as the world wraps it."""
    return se2_compose(a, b, wrap=wrap_angle_atan2)


def _fault_where(f: Fault, index: int) -> str:
    return (
        f"faults[{index}] ({f.kind}, line {f.line})" if f.line is not None else f"faults[{index}] ({f.kind})"
    )


# ------------------------------------------------------------------------------------------------
# Scheduling shared by both injectors
# ------------------------------------------------------------------------------------------------


class _Schedule:
    """Which faults are active; turns a new sim time into (ended, started) lists, in order."""

    def __init__(self, faults: Sequence[tuple[int, Fault]], owner: str):
        self.items = list(faults)
        self.owner = owner
        self.started: set[int] = set()
        self.active: list[int] = []  # in start order (for "last started wins")
        self.done: set[int] = set()
        self.t: float | None = None

    def advance(self, t: float) -> tuple[list[int], list[int], list[int]]:
        """Returns (ended, started, flashed): flashed faults started and ended since the last call."""
        if not math.isfinite(t):
            raise ValueError(f"{self.owner}.apply: sim time must be finite, got {t!r}")
        if self.t is not None and t < self.t - 1e-12:
            raise ValueError(
                f"{self.owner}.apply: sim time went back from {self.t} to {t}; build a new injector "
                "(or call finish()) per episode"
            )
        self.t = t
        t = t + TIME_EPS_S
        ended = [i for i in self.active if t >= self.items[i][1].end_s]
        for i in ended:
            self.active.remove(i)
            self.done.add(i)
        started, flashed = [], []
        order = sorted(
            (i for i in range(len(self.items)) if i not in self.started and self.items[i][1].at_s <= t),
            key=lambda i: (self.items[i][1].at_s, i),
        )
        for i in order:
            self.started.add(i)
            if t >= self.items[i][1].end_s:
                flashed.append(i)
                self.done.add(i)
            else:
                started.append(i)
                self.active.append(i)
        return ended, started, flashed

    def active_of(self, kinds: str | tuple[str, ...]) -> list[int]:
        kinds = (kinds,) if isinstance(kinds, str) else kinds
        return [i for i in self.active if self.items[i][1].kind in kinds]


def _event(
    t: float, index: int, fault: Fault, phase: str, extra: Mapping[str, Any] | None = None
) -> FaultEvent:
    detail: dict[str, Any] = {
        "index": index,
        "line": fault.line,
        "at_s": fault.at_s,
        "duration_s": fault.duration_s,
    }
    detail["params"] = _plain(fault.params)
    if extra:
        detail.update(_plain(dict(extra)))
    ev = FaultEvent(float(t), fault.kind, phase, detail)
    log.info("fault %s %s at t=%.3f (faults[%d], line %s)", fault.kind, phase, t, index, fault.line)
    return ev


def _select(scenario_faults: Sequence[Fault], kinds: tuple[str, ...], owner: str) -> list[tuple[int, Fault]]:
    out = []
    for i, f in enumerate(scenario_faults):
        if not isinstance(f, Fault):
            raise TypeError(
                f"{owner}: scenario_faults[{i}] must be a cosim.scenario.Fault, got {type(f).__name__}"
            )
        if f.kind in kinds:
            out.append((i, f))
    return out


def _children(rng: np.random.Generator, n: int, owner: str) -> list[np.random.Generator]:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"{owner}: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return list(rng.spawn(n)) if n else []


# ------------------------------------------------------------------------------------------------
# Render state the world's render_state() does not carry (yet)
# ------------------------------------------------------------------------------------------------


def _fault_geoms(model: mujoco.MjModel) -> np.ndarray:
    ids = [i for i in range(model.ngeom) if model.geom(i).name.startswith(("obstacle_", "occluder_"))]
    return np.array(ids, dtype=int)


def render_state_extra(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Light direction, headlight and fault-geom shapes: what ``World.render_state`` leaves out.

    The world node merges this into the render state it sends (``{**world.render_state(),
    **render_state_extra(world.model)}``) and sensor processes call
    :func:`apply_render_state_extra` after ``World.apply_render_state``. Without it, lighting
    direction and ambient faults and cylinder obstacles are seen by the world only.
    """
    fg = _fault_geoms(model)
    return {
        "light_dir": model.light_dir.copy(),
        "headlight_ambient": np.asarray(model.vis.headlight.ambient, dtype=np.float64).copy(),
        "headlight_diffuse": np.asarray(model.vis.headlight.diffuse, dtype=np.float64).copy(),
        "fault_geom_ids": fg.copy(),
        "fault_geom_type": model.geom_type[fg].astype(np.int32),
        "fault_geom_size": model.geom_size[fg].copy(),
        "fault_geom_rbound": model.geom_rbound[fg].copy(),
        "fault_geom_aabb": model.geom_aabb[fg].copy(),
    }


def apply_render_state_extra(
    model: mujoco.MjModel, data: mujoco.MjData, state: Mapping[str, np.ndarray]
) -> None:
    """Apply :func:`render_state_extra` output (after ``World.apply_render_state``)."""
    if "light_dir" not in state:
        return
    ld = np.asarray(state["light_dir"])
    if ld.shape != model.light_dir.shape:
        raise ValueError(
            f"apply_render_state_extra: light_dir has shape {ld.shape}, model has {model.light_dir.shape}"
            " (was the same scene built?)"
        )
    model.light_dir[:] = ld
    model.vis.headlight.ambient[:] = state["headlight_ambient"]
    model.vis.headlight.diffuse[:] = state["headlight_diffuse"]
    fg = np.asarray(state["fault_geom_ids"], dtype=int)
    if fg.size:
        if fg.max() >= model.ngeom:
            raise ValueError(
                "apply_render_state_extra: fault geom ids outside this model (same scene built?)"
            )
        model.geom_type[fg] = state["fault_geom_type"]
        model.geom_size[fg] = state["fault_geom_size"]
        model.geom_rbound[fg] = state["fault_geom_rbound"]
        model.geom_aabb[fg] = state["fault_geom_aabb"]
    mujoco.mj_camlight(model, data)


# ------------------------------------------------------------------------------------------------
# World faults
# ------------------------------------------------------------------------------------------------


@dataclass
class _Slip:
    """Poisson slip bursts of one odometry fault (next burst drawn when the previous ends)."""

    rng: np.random.Generator
    next_t: float = math.inf
    burst: tuple[float, float, str] | None = None  # (start, end, side)
    count: int = 0


@dataclass
class _Body:
    """A pre-allocated mocap fault body and the model values to restore."""

    name: str
    geom: int
    mocap: int
    type0: int
    size0: np.ndarray
    rbound0: float
    aabb0: np.ndarray
    pos0: np.ndarray
    quat0: np.ndarray


class WorldFaults:
    """Odometry, pose-drift, lighting, obstacle and occlusion faults acting on a :class:`World`.

    Build one per episode, after ``world.reset(start_pose)`` (the true start pose and the
    camera's start view are read then); call :meth:`apply` with the sim time after every
    ``world.step``, publish :meth:`odometry` instead of ``world.odometry()``, and call
    :meth:`finish` at the end of the episode so the next one starts from the unfaulted world
    (lights and obstacles live in the model, which ``World.reset`` does not touch).
    """

    def __init__(self, scenario_faults: Sequence[Fault], world: World, rng: np.random.Generator):
        self.world = world
        self.model, self.data = world.model, world.data
        self._items = _select(scenario_faults, WORLD_KINDS, "WorldFaults")
        self._sched = _Schedule(self._items, "WorldFaults")
        self._rngs = _children(rng, len(self._items), "WorldFaults")
        gt = world.ground_truth()
        self.start_pose = (gt.x, gt.y, gt.yaw)
        self._base: dict[str, Any] = {}
        self._last_t: float | None = None

        # odometry: slip processes, random-walk error transform E (out = O * E * W)
        self._slip: dict[int, _Slip] = {}
        self._err = (0.0, 0.0, 0.0)
        # pose drift: fixed offsets plus their random extra, drawn now (determinism)
        self._offsets: dict[int, tuple[float, float, float]] = {}
        # lighting flicker phases
        self._phase: dict[int, float] = {}
        # obstacles/occluders
        self._bodies = self._find_bodies()
        self._slot: dict[int, str] = {}
        self._placed: dict[int, dict[str, Any]] = {}
        self.footprints: list[dict[str, Any]] = []
        """Every obstacle/occluder this episode placed, where it was placed (the report's plot)."""
        for k, (idx, f) in enumerate(self._items):
            p = f.params
            if f.kind == "odometry":
                _check_type(p, OdometryFault, f, idx)
                if p.slip_rate_hz > 0:
                    self._slip[k] = _Slip(self._rngs[k])
            elif f.kind == "pose_drift":
                _check_type(p, PoseDriftFault, f, idx)
                g = self._rngs[k]
                ex = g.normal(0.0, p.position_std_m, 2) if p.position_std_m > 0 else np.zeros(2)
                ey = math.radians(g.normal(0.0, p.yaw_std_deg)) if p.yaw_std_deg > 0 else 0.0
                self._offsets[k] = (p.x_m + float(ex[0]), p.y_m + float(ex[1]), math.radians(p.yaw_deg) + ey)
            elif f.kind == "lighting":
                _check_type(p, LightingFault, f, idx)
                self._phase[k] = float(self._rngs[k].uniform(0.0, 2 * math.pi))
            elif f.kind == "obstacle":
                _check_type(p, ObstacleFault, f, idx)
                if min(p.size_m[0], p.size_m[2]) <= 0 or (p.shape == "box" and p.size_m[1] <= 0):
                    raise ValueError(
                        f"WorldFaults: {_fault_where(f, idx)}: obstacle.size_m must be > 0, got {p.size_m}"
                    )
            elif f.kind == "occlusion":
                _check_type(p, OcclusionFault, f, idx)
        self._allocate("obstacle", [n for n in self._bodies if n.startswith("obstacle_")])
        self._allocate("occlusion", [n for n in self._bodies if n.startswith("occluder_")])
        self._occlusion_plan = {
            k: self._plan_occluder(f.params) for k, (_, f) in enumerate(self._items) if f.kind == "occlusion"
        }

    # ------------------------------------------------------------------ public
    def apply(self, t: float) -> list[FaultEvent]:
        """Bring the world to the faults of sim time ``t``; returns the events of this call."""
        t = float(t)
        ended, started, flashed = self._sched.advance(t)
        events: list[FaultEvent] = []
        changed: set[str] = set()
        for k in ended:
            idx, f = self._items[k]
            changed.add(f.kind)
            extra = self._on_end(k, t)
            events.append(_event(t, idx, f, "end", extra))
        for k in started + flashed:
            idx, f = self._items[k]
            changed.add(f.kind)
            extra = self._on_start(k, t)
            events.append(_event(t, idx, f, "start", extra))
        for k in flashed:
            idx, f = self._items[k]
            extra = self._on_end(k, t)
            events.append(_event(t, idx, f, "end", extra))
        slips = self._update_slip(t)
        events += slips
        if "odometry" in changed or slips:
            self._compose_odometry()
        if "lighting" in changed or self._flickering():
            self._compose_lighting(t)
        moved = self._move_obstacles(t)
        if moved or changed & {"obstacle", "occlusion"}:
            self.world.forward()
        self._update_drift(t)
        self._last_t = t
        return events

    def finish(self, t: float | None = None) -> list[FaultEvent]:
        """End every active fault now (events at ``t``, default the last apply time) and restore."""
        t = float(t if t is not None else (self._last_t if self._last_t is not None else 0.0))
        events = []
        for k in list(self._sched.active):
            idx, f = self._items[k]
            self._sched.active.remove(k)
            self._sched.done.add(k)
            events.append(_event(t, idx, f, "end", self._on_end(k, t)))
        for k in range(len(self._items)):
            self._sched.started.add(k)
        self._compose_odometry()
        self._compose_lighting(t)
        self.world.forward()
        return events

    def odometry(self) -> Odometry:
        """The wheel odometry to publish: ``world.odometry()`` with origin offset and drift.

        ``pose = O * E * W``: ``W`` the world's encoder odometry, ``E`` the accumulated random-walk
        drift (heading errors rotate all later motion, as real odometry drift does), ``O`` the
        believed start pose while a ``pose_drift`` fault is active. Without such faults this is
        ``world.odometry()`` unchanged. The twist is the world's.
        """
        w = self.world.odometry()
        off = self.believed_start_offset()
        if self._err == (0.0, 0.0, 0.0) and off == (0.0, 0.0, 0.0):
            return w
        x, y, yaw = _se2_mul(off, _se2_mul(self._err, (w.x, w.y, w.yaw)))
        return Odometry(w.stamp, x, y, yaw, w.v, w.w)

    def believed_start_offset(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the believed start pose in the true start frame (sum of active pose drifts)."""
        ks = [k for k in self._sched.active_of("pose_drift")]
        if not ks:
            return (0.0, 0.0, 0.0)
        x = sum(self._offsets[k][0] for k in ks)
        y = sum(self._offsets[k][1] for k in ks)
        yaw = sum(self._offsets[k][2] for k in ks)
        return (x, y, wrap_angle_atan2(yaw))

    def believed_start_pose_world(self) -> tuple[float, float, float]:
        """Where the robot believes it started, in world coordinates (true start * offset)."""
        return _se2_mul(self.start_pose, self.believed_start_offset())

    @property
    def active_kinds(self) -> list[str]:
        return [self._items[k][1].kind for k in self._sched.active]

    # ------------------------------------------------------------------ start / end hooks
    def _on_start(self, k: int, t: float) -> dict[str, Any]:
        idx, f = self._items[k]
        p = f.params
        if f.kind == "odometry":
            if k in self._slip:
                self._slip[k].next_t = f.at_s + float(self._slip[k].rng.exponential(1.0 / p.slip_rate_hz))
            return {}
        if f.kind == "pose_drift":
            x, y, yaw = self._offsets[k]
            return {"offset": {"x_m": x, "y_m": y, "yaw_deg": math.degrees(yaw)}}
        if f.kind == "lighting":
            return {"ir_tint_applied_in": "camera"} if p.ir_tint > 0 else {}
        if f.kind == "obstacle":
            return self._place_obstacle(k, t)
        if f.kind == "occlusion":
            return self._place_occluder(k)
        return {}

    def _on_end(self, k: int, t: float) -> dict[str, Any]:
        idx, f = self._items[k]
        if f.kind == "odometry" and k in self._slip:
            s = self._slip[k]
            s.burst, s.next_t = None, math.inf
            return {"slip_bursts": s.count}
        if f.kind in ("obstacle", "occlusion"):
            self._restore_body(self._slot[k])
            self._placed.pop(k, None)
        return {}

    # ------------------------------------------------------------------ odometry
    def _update_slip(self, t: float) -> list[FaultEvent]:
        events = []
        for k, s in self._slip.items():
            if k not in self._sched.active:
                continue
            idx, f = self._items[k]
            p = f.params
            while True:
                if s.burst is not None:
                    if t + TIME_EPS_S < s.burst[1]:
                        break
                    events.append(_event(t, idx, f, "end", {"slip_burst": s.count, "side": s.burst[2]}))
                    s.next_t = s.burst[1] + float(s.rng.exponential(1.0 / p.slip_rate_hz))
                    s.burst = None
                if s.next_t > t + TIME_EPS_S or s.next_t >= f.end_s:
                    break
                side = ("both", "left", "right")[int(s.rng.integers(3))]
                s.burst = (s.next_t, s.next_t + p.slip_duration_s, side)
                s.count += 1
                events.append(
                    _event(
                        t,
                        idx,
                        f,
                        "start",
                        {
                            "slip_burst": s.count,
                            "side": side,
                            "fraction": p.slip_fraction,
                            "burst_at_s": s.next_t,
                        },
                    )
                )
        return events

    def _compose_odometry(self) -> None:
        active = self._sched.active_of("odometry")
        bursts = [s.burst for k, s in self._slip.items() if k in active and s.burst is not None]
        if not active and not bursts:
            if "odometry" in self._base:
                b = self._base.pop("odometry")
                self.world.set_odometry_error(**b)
            return
        if "odometry" not in self._base:
            e = self.world.odom_error
            self._base["odometry"] = {
                "wheel_scale_error": e.wheel_scale_error,
                "left_scale_error": e.left_scale_error,
                "right_scale_error": e.right_scale_error,
                "yaw_rate_bias": e.yaw_rate_bias,
            }
        b = self._base["odometry"]
        sl = 1.0 + b["wheel_scale_error"] + b["left_scale_error"]
        sr = 1.0 + b["wheel_scale_error"] + b["right_scale_error"]
        bias = b["yaw_rate_bias"]
        for k in active:
            p = self._items[k][1].params
            sl *= 1.0 + p.wheel_scale_error + p.wheel_scale_error_left
            sr *= 1.0 + p.wheel_scale_error + p.wheel_scale_error_right
            bias += math.radians(p.yaw_rate_bias_dps)
            s = self._slip.get(k)
            if s is not None and s.burst is not None:
                over = 1.0 / (1.0 - min(p.slip_fraction, MAX_SLIP_FRACTION))
                if s.burst[2] in ("both", "left"):
                    sl *= over
                if s.burst[2] in ("both", "right"):
                    sr *= over
        self.world.set_odometry_error(0.0, sl - 1.0, sr - 1.0, bias)

    def _update_drift(self, t: float) -> None:
        """Random-walk drift: E <- N * E with N a shift and a rotation about the believed position."""
        active = [k for k in self._sched.active_of("odometry")]
        prev = self._last_t
        if prev is None or not active:
            return
        dt = t - max(prev, min(self._items[k][1].at_s for k in active))
        if dt <= 0:
            return
        w = self.world.odometry()
        px, py, _ = _se2_mul(self._err, (w.x, w.y, w.yaw))
        for k in active:
            p = self._items[k][1].params
            if p.drift_xy_m_sqrt_s <= 0 and p.drift_yaw_deg_sqrt_s <= 0:
                continue
            g = self._rngs[k]
            dxy = (
                g.normal(0.0, p.drift_xy_m_sqrt_s * math.sqrt(dt), 2)
                if p.drift_xy_m_sqrt_s > 0
                else (0.0, 0.0)
            )
            dth = (
                g.normal(0.0, math.radians(p.drift_yaw_deg_sqrt_s) * math.sqrt(dt))
                if p.drift_yaw_deg_sqrt_s > 0
                else 0.0
            )
            # N = T(d) * T(p) R(dth) T(-p)
            c, s = math.cos(dth), math.sin(dth)
            n = (px - c * px + s * py + float(dxy[0]), py - s * px - c * py + float(dxy[1]), float(dth))
            self._err = _se2_mul(n, self._err)

    # ------------------------------------------------------------------ lighting
    def _flickering(self) -> bool:
        return any(
            self._items[k][1].params.flicker_hz > 0 and self._items[k][1].params.flicker_depth > 0
            for k in self._sched.active_of("lighting")
        )

    def _compose_lighting(self, t: float) -> None:
        m = self.model
        active = self._sched.active_of("lighting")
        if not active:
            if "lighting" in self._base:
                b = self._base.pop("lighting")
                m.light_diffuse[:] = b["diffuse"]
                m.light_active[:] = b["active"]
                m.light_dir[:] = b["dir"]
                m.vis.headlight.ambient[:] = b["ambient"]
                m.vis.headlight.diffuse[:] = b["head_diffuse"]
                mujoco.mj_camlight(m, self.data)
            return
        if "lighting" not in self._base:
            self._base["lighting"] = {
                "diffuse": m.light_diffuse.copy(),
                "active": m.light_active.copy(),
                "dir": m.light_dir.copy(),
                "ambient": np.array(m.vis.headlight.ambient, dtype=np.float64),
                "head_diffuse": np.array(m.vis.headlight.diffuse, dtype=np.float64),
            }
        b = self._base["lighting"]
        diffuse = b["diffuse"].copy()
        act = b["active"].copy()
        ambient = b["ambient"].copy()
        head = b["head_diffuse"].copy()
        directional = m.light_type == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
        if any(self._items[k][1].params.night for k in active):
            act = act & ~directional
            diffuse[~directional] *= NIGHT_LAMP_FACTOR
            ambient *= NIGHT_AMBIENT_FACTOR
            head *= NIGHT_HEADLIGHT_DIFFUSE_FACTOR
        gain = np.ones(3)
        direction = b["dir"][0].copy() if m.nlight else None
        explicit_ambient: float | None = None
        for k in active:  # start order: later overrides win
            p = self._items[k][1].params
            gain *= p.intensity * np.asarray(p.color, dtype=np.float64)
            if p.flicker_hz > 0 and p.flicker_depth > 0:
                ph = 2 * math.pi * p.flicker_hz * (t - self._items[k][1].at_s) + self._phase[k]
                gain *= 1.0 - p.flicker_depth * 0.5 * (1.0 + math.sin(ph))
            if p.ambient is not None:
                explicit_ambient = p.ambient
            if direction is not None and (p.azimuth_deg is not None or p.elevation_deg is not None):
                direction = self._light_direction(b["dir"][0], p.azimuth_deg, p.elevation_deg)
        # MuJoCo's headlight stands for the light scattered around the room by the scene's lights, so
        # it follows their intensity and colour; an explicit ambient level replaces the level only.
        colour = np.ones(3)
        for k in active:
            colour *= np.asarray(self._items[k][1].params.color, dtype=np.float64)
        if explicit_ambient is not None:
            ambient = np.full(3, explicit_ambient) * colour
        else:
            ambient = ambient * gain
        head = head * gain
        m.light_diffuse[:] = diffuse * gain
        m.light_active[:] = act
        if direction is not None:
            m.light_dir[0] = direction
        m.vis.headlight.ambient[:] = ambient
        m.vis.headlight.diffuse[:] = head
        mujoco.mj_camlight(m, self.data)

    def _light_direction(self, base: np.ndarray, az_deg: float | None, el_deg: float | None) -> np.ndarray:
        """Main light shining *from* azimuth ``az`` (dock frame, 0 = from the room onto the dock face)
        at elevation ``el`` above the horizon; a missing one keeps the scene's value."""
        dyaw = self.world.build.dock_pose[2]
        bx, by, bz = (float(v) for v in base)
        base_el = math.degrees(math.asin(max(-1.0, min(1.0, -bz))))
        base_az = (
            math.degrees(wrap_angle_atan2(math.atan2(-by, -bx) - dyaw)) if math.hypot(bx, by) > 1e-9 else 0.0
        )
        az = math.radians(az_deg if az_deg is not None else base_az) + dyaw
        el = math.radians(el_deg if el_deg is not None else base_el)
        return np.array([-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el)])

    # ------------------------------------------------------------------ obstacles / occluders
    def _find_bodies(self) -> dict[str, _Body]:
        m, d = self.model, self.data
        out = {}
        for gid in _fault_geoms(m):
            name = m.geom(gid).name
            mid = int(m.body_mocapid[m.geom_bodyid[gid]])
            if mid < 0:
                continue
            out[name] = _Body(
                name,
                int(gid),
                mid,
                int(m.geom_type[gid]),
                m.geom_size[gid].copy(),
                float(m.geom_rbound[gid]),
                m.geom_aabb[gid].copy(),
                d.mocap_pos[mid].copy(),
                d.mocap_quat[mid].copy(),
            )
        return out

    def _allocate(self, kind: str, names: list[str]) -> None:
        """Give each fault of ``kind`` a body; faults that do not overlap in time share one."""
        free_at = {n: -math.inf for n in sorted(names)}
        ks = sorted(
            (k for k, (_, f) in enumerate(self._items) if f.kind == kind),
            key=lambda k: self._items[k][1].at_s,
        )
        for k in ks:
            idx, f = self._items[k]
            slot = next((n for n, ft in free_at.items() if ft <= f.at_s), None)
            if slot is None:
                raise ValueError(
                    f"WorldFaults: {_fault_where(f, idx)}: more than {len(names)} {kind} faults at the same "
                    f"time; the scene has {len(names)} bodies for them ({', '.join(sorted(names)) or 'none'})"
                )
            self._slot[k] = slot
            free_at[slot] = f.end_s

    def _footprint(
        self, kind: str, shape: str, half: Sequence[float], x: float, y: float, yaw: float, t: float
    ) -> None:
        fp: dict[str, Any] = {"kind": kind, "center": [float(x), float(y)], "at_s": float(t)}
        if shape == "cylinder":
            fp["radius"] = float(half[0])
        else:
            fp["size"] = [2.0 * float(half[0]), 2.0 * float(half[1])]
            fp["yaw"] = float(yaw)
        self.footprints.append(fp)

    def _set_body(
        self, name: str, shape: str, half: Sequence[float], x: float, y: float, z: float, yaw: float
    ) -> None:
        """Shape, size and pose of a fault body (what ``World.place_obstacle`` does, plus cylinders)."""
        body = self._bodies[name]
        m, d = self.model, self.data
        g = body.geom
        if shape == "cylinder":
            r, h = float(half[0]), float(half[2])
            m.geom_type[g] = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
            m.geom_size[g] = (r, h, 0.0)
            m.geom_rbound[g] = math.hypot(r, h)
            m.geom_aabb[g] = (0.0, 0.0, 0.0, r, r, h)
        else:
            hs = np.asarray(half, dtype=float)
            m.geom_type[g] = int(mujoco.mjtGeom.mjGEOM_BOX)
            m.geom_size[g] = hs
            m.geom_rbound[g] = float(np.linalg.norm(hs))
            m.geom_aabb[g] = (0.0, 0.0, 0.0, *hs)
        d.mocap_pos[body.mocap] = (x, y, z)
        d.mocap_quat[body.mocap] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))

    def _restore_body(self, name: str) -> None:
        b = self._bodies[name]
        m, d = self.model, self.data
        m.geom_type[b.geom] = b.type0
        m.geom_size[b.geom] = b.size0
        m.geom_rbound[b.geom] = b.rbound0
        m.geom_aabb[b.geom] = b.aabb0
        d.mocap_pos[b.mocap] = b.pos0
        d.mocap_quat[b.mocap] = b.quat0

    def _dock_to_world(self, dx: float, dy: float) -> tuple[float, float]:
        return self.world.build.dock_frame_point(dx, dy)

    def _place_obstacle(self, k: int, t: float) -> dict[str, Any]:
        idx, f = self._items[k]
        p: ObstacleFault = f.params
        ox, oy, oyaw = self.world.build.dock_pose
        if p.path_fraction is not None:
            sx, sy, _ = self.start_pose
            x0 = sx + p.path_fraction * (ox - sx)
            y0 = sy + p.path_fraction * (oy - sy)
        else:
            x0, y0 = self._dock_to_world(p.x_m, p.y_m)
        c, s = math.cos(oyaw), math.sin(oyaw)
        v = (c * p.velocity_mps[0] - s * p.velocity_mps[1], s * p.velocity_mps[0] + c * p.velocity_mps[1])
        if p.shape == "cylinder":
            half = (p.size_m[0] / 2, p.size_m[0] / 2, p.size_m[2] / 2)
        else:
            half = tuple(float(v_) / 2 for v_ in p.size_m)
        plan = {
            "slot": self._slot[k],
            "origin": (x0, y0),
            "velocity": v,
            "half": half,
            "yaw": oyaw + math.radians(p.yaw_deg),
            "shape": p.shape,
        }
        self._placed[k] = plan
        x, y = self._obstacle_xy(plan, t - f.at_s)
        gt = self.world.ground_truth()
        reach = math.hypot(*self.world.robot.footprint_half_extents) + math.hypot(half[0], half[1])
        if math.hypot(x - gt.x, y - gt.y) < reach:
            log.warning(
                "WorldFaults: %s placed at (%.2f, %.2f), within %.2f m of the robot: it may start in contact",
                _fault_where(f, idx),
                x,
                y,
                reach,
            )
        z = self.world.build.ground_height(x, y) + half[2]
        self._set_body(plan["slot"], p.shape, half, x, y, z, plan["yaw"])
        self._footprint("obstacle", p.shape, half, x, y, plan["yaw"], t)
        return {"body": plan["slot"], "x": x, "y": y, "z": z, "yaw": plan["yaw"], "moving": v != (0.0, 0.0)}

    def _obstacle_xy(self, plan: Mapping[str, Any], dt: float) -> tuple[float, float]:
        """Position after ``dt`` s of straight motion, stopped at the room's walls."""
        x0, y0 = plan["origin"]
        vx, vy = plan["velocity"]
        x, y = x0 + vx * dt, y0 + vy * dt
        if (vx, vy) == (0.0, 0.0):
            return x0, y0
        xmin, ymin, xmax, ymax = self.world.build.room
        r = math.hypot(plan["half"][0], plan["half"][1])
        return (min(max(x, xmin + r), xmax - r), min(max(y, ymin + r), ymax - r))

    def _move_obstacles(self, t: float) -> bool:
        moved = False
        for k, plan in self._placed.items():
            if plan.get("velocity", (0.0, 0.0)) == (0.0, 0.0):
                continue
            f = self._items[k][1]
            x, y = self._obstacle_xy(plan, t - f.at_s)
            body = self._bodies[plan["slot"]]
            z = self.world.build.ground_height(x, y) + plan["half"][2]
            self.data.mocap_pos[body.mocap] = (x, y, z)
            moved = True
        return moved

    def _plan_occluder(self, p: OcclusionFault) -> dict[str, Any]:
        """Thin box across the camera's start line of sight hiding ``covers`` of the dock face width.

        In plan view, from the colour camera's start position: the bearings of the face's two
        ends span the face; the hidden part of that span (left = larger bearing, the robot's
        left) is covered exactly by a box perpendicular to its middle bearing, placed
        ``distance_m`` in front of the face along that bearing.
        """
        m, d = self.model, self.data
        cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "d455_color")
        if cam < 0:
            raise ValueError("WorldFaults: occlusion fault needs the camera 'd455_color' in the model")
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        cx, cy = float(d.cam_xpos[cam][0]), float(d.cam_xpos[cam][1])
        ox, oy, oyaw = self.world.build.dock_pose
        ends = [self._dock_to_world(0.0, s * DOCK_HALF_WIDTH) for s in (-1.0, 1.0)]
        ref = math.atan2(oy - cy, ox - cx)
        bear = sorted(ref + wrap_angle_atan2(math.atan2(ey - cy, ex - cx) - ref) for ex, ey in ends)
        lo, hi = bear
        width = (hi - lo) * p.covers
        if p.side == "left":
            a0, a1 = hi - width, hi
        elif p.side == "right":
            a0, a1 = lo, lo + width
        else:
            mid = (lo + hi) / 2
            a0, a1 = mid - width / 2, mid + width / 2
        beta = (a0 + a1) / 2
        ux, uy = math.cos(beta), math.sin(beta)
        # where the middle ray meets the face line (dock-frame x = 0)
        nx, ny = math.cos(oyaw), math.sin(oyaw)
        denom = ux * nx + uy * ny
        r_face = (
            ((ox - cx) * nx + (oy - cy) * ny) / denom if abs(denom) > 1e-9 else math.hypot(ox - cx, oy - cy)
        )
        r = r_face - p.distance_m
        if r < 0.1:
            log.warning("WorldFaults: occluder would stand %.2f m from the camera; moved to 0.1 m", r)
            r = 0.1
        half_w = r * math.tan((a1 - a0) / 2)
        x, y = cx + r * ux, cy + r * uy
        return {
            "x": x,
            "y": y,
            "yaw": beta,
            "half": (OCCLUDER_THICKNESS_M / 2, half_w, p.height_m / 2),
            "camera_xy": (cx, cy),
        }

    def _place_occluder(self, k: int) -> dict[str, Any]:
        plan = self._occlusion_plan[k]
        name = self._slot[k]
        z = self.world.build.ground_height(plan["x"], plan["y"]) + plan["half"][2]
        self._set_body(name, "box", plan["half"], plan["x"], plan["y"], z, plan["yaw"])
        self._footprint(
            "occlusion", "box", plan["half"], plan["x"], plan["y"], plan["yaw"], self._items[k][1].at_s
        )
        self._placed[k] = {"slot": name}
        return {
            "body": name,
            "x": plan["x"],
            "y": plan["y"],
            "yaw": plan["yaw"],
            "width_m": 2 * plan["half"][1],
        }


def _check_type(p: Any, cls: type, f: Fault, idx: int) -> None:
    if not isinstance(p, cls):
        raise TypeError(f"{_fault_where(f, idx)}: params must be {cls.__name__}, got {type(p).__name__}")


# ------------------------------------------------------------------------------------------------
# Sensor faults
# ------------------------------------------------------------------------------------------------


def _p_combined(base: float, extra: Sequence[float]) -> float:
    q = 1.0 - min(1.0, max(0.0, base))
    for p in extra:
        q *= 1.0 - p
    return 1.0 - q


class SensorFaults:
    """Camera, depth, LiDAR and IMU faults (plus the lighting faults' infrared tint, in the camera).

    Each sensor process builds one with the sensors it owns (others ``None``: their faults are
    ignored there) and calls :meth:`apply` every tick before producing data. Camera/depth
    ``enabled: false`` switch ``D455.config.enable_color`` / ``enable_depth``; for the LiDAR,
    whose class has no such switch, the node asks :meth:`drop_lidar_frame` before publishing a
    frame (covers ``enabled`` and ``frame_drop``).
    """

    def __init__(
        self,
        scenario_faults: Sequence[Fault],
        camera: Any | None,
        lidar: Any | None,
        imu: Any | None,
        rng: np.random.Generator,
    ):
        self.camera, self.lidar, self.imu = camera, lidar, imu
        kinds = []
        if camera is not None:
            kinds += ["camera", "depth", "lighting"]
        if lidar is not None:
            kinds.append("lidar")
        if imu is not None:
            kinds.append("imu")
        items = _select(scenario_faults, tuple(kinds), "SensorFaults")
        # lighting faults matter here only for their infrared tint
        items = [(i, f) for i, f in items if f.kind != "lighting" or f.params.ir_tint > 0]
        checks = {"camera": CameraFault, "depth": DepthFault, "lidar": LidarFault, "imu": ImuFault}
        for i, f in items:
            if f.kind in checks:
                _check_type(f.params, checks[f.kind], f, i)
        self._items = items
        self._sched = _Schedule(items, "SensorFaults")
        children = _children(rng, 1, "SensorFaults")
        self._drop_rng = children[0]
        self._base: dict[str, dict[str, Any]] = {}
        self._imu_offset = (np.zeros(3), np.zeros(3))
        self._lidar_enabled = True
        self._lidar_drop = 0.0
        self._last_t: float | None = None

    # ------------------------------------------------------------------ public
    def apply(self, t: float) -> list[FaultEvent]:
        """Bring the sensors to the faults of sim time ``t``; returns the events of this call."""
        t = float(t)
        ended, started, flashed = self._sched.advance(t)
        events: list[FaultEvent] = []
        for k in ended:
            idx, f = self._items[k]
            events.append(_event(t, idx, f, "end", self._where(f)))
        for k in started + flashed:
            idx, f = self._items[k]
            events.append(_event(t, idx, f, "start", self._where(f)))
        for k in flashed:
            idx, f = self._items[k]
            events.append(_event(t, idx, f, "end", self._where(f)))
        changed = {self._items[k][1].kind for k in ended + started + flashed}
        if changed & {"camera", "lighting"}:
            self._compose_color()
        if "depth" in changed:
            self._compose_depth()
        if "lidar" in changed:
            self._compose_lidar()
        if "imu" in changed:
            self._compose_imu()
        self._last_t = t
        return events

    def finish(self, t: float | None = None) -> list[FaultEvent]:
        """End every active fault now and restore the sensors."""
        t = float(t if t is not None else (self._last_t if self._last_t is not None else 0.0))
        events = []
        for k in list(self._sched.active):
            idx, f = self._items[k]
            self._sched.active.remove(k)
            events.append(_event(t, idx, f, "end", self._where(f)))
        for k in range(len(self._items)):
            self._sched.started.add(k)
        self._compose_color()
        self._compose_depth()
        self._compose_lidar()
        self._compose_imu()
        return events

    def drop_lidar_frame(self) -> bool:
        """True when the LiDAR frame just completed must not be published (disabled or dropped)."""
        if not self._lidar_enabled:
            return True
        if self._lidar_drop <= 0.0:
            return False
        return bool(self._drop_rng.random() < self._lidar_drop)

    @staticmethod
    def _where(f: Fault) -> dict[str, Any]:
        return {"applied_in": "camera", "effect": "ir_tint"} if f.kind == "lighting" else {}

    # ------------------------------------------------------------------ helpers
    def _snapshot(
        self, group: str, active: bool, take: Callable[[], dict[str, Any]], put: Callable[[dict], None]
    ) -> dict | None:
        """Snapshot on first use, restore (and return None) when nothing is active any more."""
        if not active:
            if group in self._base:
                put(self._base.pop(group))
            return None
        if group not in self._base:
            self._base[group] = take()
        return self._base[group]

    def _params(self, kind: str) -> list[Any]:
        return [self._items[k][1].params for k in self._sched.active_of(kind)]

    # ------------------------------------------------------------------ camera (colour)
    def _compose_color(self) -> None:
        cam = self.camera
        if cam is None:
            return
        ch = cam.color_chain
        sensor, blur, cast, expo = ch["sensor"], ch["blur"], ch["cast"], ch["exposure"]
        drop = cam.color_drop

        def take() -> dict[str, Any]:
            return {
                "sensor_scale": sensor.scale,
                "blur_scale": blur.scale,
                "cast": (cast.enabled, cast.scale, cast.gains.copy(), cast.purple),
                "expo": (expo.enabled, expo.scale, expo.gain, expo.jitter),
                "drop": (drop.enabled, drop.scale, drop.prob),
                "enable": cam.config.enable_color,
            }

        def put(b: dict[str, Any]) -> None:
            sensor.scale, blur.scale = b["sensor_scale"], b["blur_scale"]
            cast.enabled, cast.scale, cast.gains, cast.purple = b["cast"]
            expo.enabled, expo.scale, expo.gain, expo.jitter = b["expo"]
            drop.enabled, drop.scale, drop.prob = b["drop"]
            cam.config.enable_color = b["enable"]

        cams = self._params("camera")
        irs = [p.ir_tint for p in self._params("lighting")]
        b = self._snapshot("color", bool(cams or irs), take, put)
        if b is None:
            return
        sensor.scale = b["sensor_scale"] * math.prod(p.noise_scale for p in cams)
        blur.scale = b["blur_scale"] * math.prod(p.motion_blur for p in cams)
        c_en, c_s, c_g, c_p = b["cast"]
        on = c_en and c_s > 0
        gains = (1.0 + (c_g - 1.0) * c_s) if on else np.ones(3, np.float32)
        for p in cams:
            gains = gains * np.asarray(p.color_cast, np.float32)
        cast.gains = np.asarray(gains, np.float32)
        cast.purple = _p_combined(c_p * c_s if on else 0.0, irs)
        cast.scale, cast.enabled = 1.0, True
        e_en, e_s, e_g, e_j = b["expo"]
        on = e_en and e_s > 0
        expo.gain = (1.0 + (e_g - 1.0) * e_s if on else 1.0) * math.prod(p.exposure_gain for p in cams)
        expo.jitter = e_j * e_s if on else 0.0
        expo.scale, expo.enabled = 1.0, True
        d_en, d_s, d_p = b["drop"]
        drop.prob = _p_combined(d_p * d_s if d_en else 0.0, [p.frame_drop for p in cams])
        drop.scale, drop.enabled = 1.0, True
        cam.config.enable_color = b["enable"] and all(p.enabled for p in cams)

    # ------------------------------------------------------------------ camera (depth)
    def _compose_depth(self) -> None:
        cam = self.camera
        if cam is None:
            return
        ch = cam.depth_chain
        noise, dropout, occl, rng_ = ch["noise"], ch["ir_dropout"], ch["occlusion"], ch["range"]
        drop = cam.depth_drop

        def take() -> dict[str, Any]:
            return {
                "noise_scale": noise.scale,
                "dropout": (dropout.enabled, dropout.scale, dropout.rate),
                "occlusion": occl.enabled,
                "range": (rng_.enabled, rng_.min_m, rng_.max_m),
                "drop": (drop.enabled, drop.scale, drop.prob),
                "enable": cam.config.enable_depth,
            }

        def put(b: dict[str, Any]) -> None:
            noise.scale = b["noise_scale"]
            dropout.enabled, dropout.scale, dropout.rate = b["dropout"]
            occl.enabled = b["occlusion"]
            rng_.enabled, rng_.min_m, rng_.max_m = b["range"]
            drop.enabled, drop.scale, drop.prob = b["drop"]
            cam.config.enable_depth = b["enable"]

        ps = self._params("depth")
        b = self._snapshot("depth", bool(ps), take, put)
        if b is None:
            return
        noise.scale = b["noise_scale"] * math.prod(p.noise_scale for p in ps)
        o_en, o_s, o_r = b["dropout"]
        dropout.rate = _p_combined(o_r * o_s if o_en else 0.0, [p.dropout for p in ps])
        dropout.scale, dropout.enabled = 1.0, True
        occl.enabled = b["occlusion"] and all(p.holes for p in ps)
        r_en, r_min, r_max = b["range"]
        mins = [p.min_range_m for p in ps if p.min_range_m is not None]
        maxs = [p.max_range_m for p in ps if p.max_range_m is not None]
        rng_.min_m = max(mins) if mins else r_min
        rng_.max_m = min(maxs) if maxs else r_max
        rng_.enabled = r_en or bool(mins or maxs)
        d_en, d_s, d_p = b["drop"]
        drop.prob = _p_combined(d_p * d_s if d_en else 0.0, [p.frame_drop for p in ps])
        drop.scale, drop.enabled = 1.0, True
        cam.config.enable_depth = b["enable"] and all(p.enabled for p in ps)

    # ------------------------------------------------------------------ lidar
    def _compose_lidar(self) -> None:
        lid = self.lidar
        if lid is None:
            return
        ang, rn, dro = lid.chain_dir["angular"], lid.chain_range["range"], lid.chain_range["dropout"]

        def take() -> dict[str, Any]:
            return {
                "ang": ang.scale,
                "range": rn.scale,
                "dropout": (dro.enabled, dro.scale, dro.rate),
                "max_range": lid.config.max_range_m,
            }

        def put(b: dict[str, Any]) -> None:
            ang.scale, rn.scale = b["ang"], b["range"]
            dro.enabled, dro.scale, dro.rate = b["dropout"]
            lid.config.max_range_m = b["max_range"]

        ps = self._params("lidar")
        self._lidar_enabled = all(p.enabled for p in ps)
        self._lidar_drop = _p_combined(0.0, [p.frame_drop for p in ps])
        b = self._snapshot("lidar", bool(ps), take, put)
        if b is None:
            return
        k = math.prod(p.noise_scale for p in ps)
        ang.scale, rn.scale = b["ang"] * k, b["range"] * k
        o_en, o_s, o_r = b["dropout"]
        dro.rate = _p_combined(o_r * o_s if o_en else 0.0, [p.dropout for p in ps])
        dro.scale, dro.enabled = 1.0, True
        maxs = [p.max_range_m for p in ps if p.max_range_m is not None]
        lid.config.max_range_m = min([b["max_range"], *maxs])

    # ------------------------------------------------------------------ imu
    def _compose_imu(self) -> None:
        imu = self.imu
        if imu is None:
            return
        ps = self._params("imu")
        gyro = np.zeros(3)
        acc = np.zeros(3)
        for p in ps:
            gyro += np.radians(np.asarray(p.gyro_bias_dps, dtype=np.float64))
            acc += np.asarray(p.accel_bias_mps2, dtype=np.float64)
        # additive on the live, random-walking bias: take off what was added, add the new sum
        g0, a0 = self._imu_offset
        imu.gyro_bias += gyro - g0
        imu.accel_bias += acc - a0
        self._imu_offset = (gyro, acc)

        def put(b: dict[str, Any]) -> None:
            imu.noise_scale = b["noise_scale"]

        b = self._snapshot("imu", bool(ps), lambda: {"noise_scale": imu.noise_scale}, put)
        if b is not None:
            imu.noise_scale = b["noise_scale"] * math.prod(p.noise_scale for p in ps)
