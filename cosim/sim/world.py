"""Physics core of the world process (no transport): the SCOUT Mini base emulation in MuJoCo.

The world process's node (:class:`cosim.sim.world_process.WorldNode`) wraps :class:`World`.
What this class does and why:

* Fixed physics step (``WorldParams.timestep``, 2 ms); ``step(dt)`` runs ``round(dt / timestep)``
  substeps so the control period is a whole number of physics steps.
* ``set_cmd(v, w)`` emulates the SCOUT base firmware: limits, acceleration ramps, skid-steer
  kinematics with the *geometric* track (the firmware does not know the floor, so the robot turns
  slower than commanded by the effective-track factor, as the real base does) and a watchdog that
  ramps the base to a stop when commands stop for ``watchdog_s`` of sim time.
* ``odometry()`` integrates wheel *encoder angles* (quantized), never ground truth, with the same
  geometric track: it is right when driving straight and over-reports rotation when skidding.
* Ground truth, docking state and collisions are for scoring only (published under ``sim/``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from bridge.geometry import se2_relative, wrap_angle_atan2
from cosim.sim.scenes import HIDDEN_Z, Footprint, SceneBuild, build_scene, rects_overlap
from robots.scout_mini.model import WHEELS

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldParams:
    """World settings that are not properties of the robot (those are in ``ScoutMiniParams``)."""

    timestep: float = 0.002
    watchdog_s: float | None = None  # None: the robot's hardware value (0.5 s)
    dock_bump_speed_mps: float = 0.10  # touching the dock housing faster than this is a collision
    plate_touch_tolerance_m: float = 0.005  # spring travel of the charging contacts
    dock_position_tolerance_m: float = 0.05
    dock_heading_tolerance_rad: float = math.radians(5.0)
    record_imu: bool = True


@dataclass(frozen=True)
class Odometry:
    """Wheel odometry in the odom frame (origin = pose at reset), body-frame twist."""

    stamp: float
    x: float
    y: float
    yaw: float
    v: float
    w: float


@dataclass(frozen=True)
class GroundTruth:
    stamp: float
    x: float
    y: float
    z: float
    yaw: float
    roll: float
    pitch: float
    v: float  # forward speed in base_link
    vy: float  # lateral speed in base_link
    w: float  # yaw rate
    quat: tuple[float, float, float, float]
    dock_pose: tuple[float, float, float]
    docked_pose: tuple[float, float, float]


@dataclass(frozen=True)
class DockingState:
    stamp: float
    plates_touching: dict[str, bool]
    position_error_m: float
    heading_error_rad: float
    pose_in_dock: tuple[float, float, float]  # robot base pose in the dock frame
    success: bool


@dataclass(frozen=True)
class Collision:
    """A contact between the robot and something it must not hit, recorded at its onset."""

    stamp: float
    geom: str  # name of the other geom (category prefix: wall_, clutter_, obstacle_, dock_body, ...)
    category: str
    speed_mps: float
    position: tuple[float, float, float]


@dataclass
class _OdomError:
    wheel_scale_error: float = 0.0
    left_scale_error: float = 0.0
    right_scale_error: float = 0.0
    yaw_rate_bias: float = 0.0  # rad/s


def _category(name: str) -> str:
    for prefix in ("wall", "clutter", "obstacle", "occluder", "dock_body", "dock", "window"):
        if name.startswith(prefix):
            return prefix
    return "other"


@dataclass
class _Geoms:
    robot: np.ndarray
    ignore: np.ndarray  # floor / terrain / visual: never a collision
    dock_body: np.ndarray
    names: list[str] = field(default_factory=list)


class World:
    """MuJoCo world with the emulated SCOUT Mini base. See the module docstring."""

    def __init__(self, build: SceneBuild, params: WorldParams | None = None):
        self.build = build
        self.params = params or WorldParams()
        self.robot = build.robot
        self.model = build.model
        self.model.opt.timestep = self.params.timestep
        self.data = mujoco.MjData(self.model)
        m = self.model
        p = self.robot
        self._dt = float(m.opt.timestep)
        self._watchdog = float(
            self.params.watchdog_s if self.params.watchdog_s is not None else p.motion_watchdog_s
        )

        self._base_id = m.body("base_link").id
        jnt = m.joint("base_free")
        self._qadr = int(jnt.qposadr[0])
        self._vadr = int(jnt.dofadr[0])
        self._wheel_qadr = [int(m.joint(n).qposadr[0]) for n in WHEELS]
        self._wheel_vadr = [int(m.joint(n).dofadr[0]) for n in WHEELS]
        self._act = [m.actuator(n).id for n in WHEELS]
        gyro, acc = m.sensor("imu_gyro"), m.sensor("imu_accel")
        self._gyro_adr = int(gyro.adr[0])
        self._acc_adr = int(acc.adr[0])

        names = [m.geom(i).name for i in range(m.ngeom)]
        robot_bodies = {i for i in range(m.nbody) if self._is_robot_body(i)}
        robot = np.array([m.geom_bodyid[i] in robot_bodies for i in range(m.ngeom)])
        ignore = np.array([n.startswith("floor") or m.geom_contype[i] == 0 for i, n in enumerate(names)])
        # The dock (housing and plates) may be touched gently; only a bump above the speed limit counts.
        dock_body = np.array([n.startswith(("dock_body", "dock_contact")) for n in names])
        self._g = _Geoms(robot=robot, ignore=ignore, dock_body=dock_body, names=names)
        self._plates = {
            side: (m.geom(f"robot_contact_{side}").id, m.geom(f"dock_contact_{side}").id)
            for side in ("l", "r")
        }
        self._mocap: dict[str, tuple[int, int]] = {}
        for i in range(m.ngeom):
            n = names[i]
            if n.startswith(("obstacle_", "occluder_")):
                self._mocap[n] = (int(m.body_mocapid[m.geom_bodyid[i]]), i)
        self._fault_geoms = np.array(sorted(g for _, g in self._mocap.values()), dtype=int)
        self._light_base = m.light_diffuse.copy()

        r = p.wheels_radius_m
        self._r = r
        self._cmd_track = p.wheels_track_m * p.skid_cmd_track_factor
        self._odom_track = p.wheels_track_m * p.skid_odom_track_factor
        self._vmax = p.motion_max_linear_speed_mps
        self._wmax = p.motion_max_angular_speed_radps
        self._amax = p.motion_max_linear_accel_mps2
        self._alpha_max = p.motion_max_angular_accel_radps2
        self._tick = 2 * math.pi / p.motion_encoder_ticks_per_wheel_rev
        self.odom_error = _OdomError()
        self.reset()

    # ------------------------------------------------------------------------------------------
    def _is_robot_body(self, i: int) -> bool:
        m = self.model
        while i > 0:
            if i == self._base_id:
                return True
            i = int(m.body_parentid[i])
        return False

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        return self._dt

    # ------------------------------------------------------------------------------------------
    def reset(self, start_pose: Sequence[float] | None = None) -> None:
        """Put the robot at ``start_pose`` (x, y, yaw) on the ground, stopped; zero time and odometry.

        ``None`` uses the scene's default start (in the docking corridor, facing the dock).
        """
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        x, y, yaw = start_pose if start_pose is not None else self.build.info["default_start"]
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise ValueError(f"World.reset: start pose must be finite, got {start_pose!r}")
        q = self._qadr
        d.qpos[q : q + 3] = (x, y, self.build.ground_height(x, y))
        d.qpos[q + 3 : q + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        mujoco.mj_forward(m, d)
        self._target = (0.0, 0.0)
        self._ref_v = 0.0
        self._ref_w = 0.0
        self._last_cmd = -math.inf
        self._watchdog_tripped = False
        self._odom = [0.0, 0.0, 0.0]
        self._odom_vw = (0.0, 0.0)
        self._wheel_travel = [0.0, 0.0]
        self._enc_prev = self._encoders()
        self._touching: dict[int, bool] = {}
        self._collisions: list[Collision] = []
        n = 1
        self._imu_t = np.zeros(n)
        self._imu_gyro = np.zeros((n, 3))
        self._imu_acc = np.zeros((n, 3))
        self._imu_n = 0

    def forward(self) -> None:
        """Recompute derived quantities (contacts, sensors) after editing the state by hand."""
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------------------------------
    def set_cmd(self, v: float, w: float) -> None:
        """A ``cmd_vel`` (m/s, rad/s) arrived now (sim time). Clipped to the base's limits."""
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"World.set_cmd: non-finite command v={v!r} w={w!r}")
        self._target = (max(-self._vmax, min(self._vmax, v)), max(-self._wmax, min(self._wmax, w)))
        self._last_cmd = float(self.data.time)
        self._watchdog_tripped = False

    @property
    def watchdog_tripped(self) -> bool:
        return self._watchdog_tripped

    def commanded_twist(self) -> tuple[float, float]:
        """The base's ramped (v, w) reference after limits and the watchdog."""
        return (self._ref_v, self._ref_w)

    def _update_ctrl(self, now: float) -> None:
        if now - self._last_cmd > self._watchdog:
            if not self._watchdog_tripped and self._last_cmd > -math.inf:
                log.info(
                    "base watchdog: no cmd_vel for %.3f s at t=%.3f, stopping", now - self._last_cmd, now
                )
            self._watchdog_tripped = self._last_cmd > -math.inf
            tv, tw = 0.0, 0.0
        else:
            tv, tw = self._target
        dv = self._amax * self._dt
        da = self._alpha_max * self._dt
        self._ref_v += max(-dv, min(dv, tv - self._ref_v))
        self._ref_w += max(-da, min(da, tw - self._ref_w))
        half = self._ref_w * self._cmd_track / 2
        vl, vr = self._ref_v - half, self._ref_v + half
        peak = max(abs(vl), abs(vr))
        if peak > self._vmax:  # keep the curvature, lower the speed
            vl, vr = vl * self._vmax / peak, vr * self._vmax / peak
        ctrl = self.data.ctrl
        ctrl[self._act[0]] = ctrl[self._act[2]] = vl / self._r
        ctrl[self._act[1]] = ctrl[self._act[3]] = vr / self._r

    # ------------------------------------------------------------------------------------------
    def step(self, dt: float | None = None) -> int:
        """Advance by ``dt`` of sim time (a whole number of physics steps; default one step).

        Returns the number of physics steps taken. IMU samples of these steps are then available
        from :meth:`imu_samples`.
        """
        n = 1 if dt is None else int(round(dt / self._dt))
        if n < 1:
            raise ValueError(f"World.step: dt={dt!r} is shorter than the physics step {self._dt}")
        m, d = self.model, self.data
        if self.params.record_imu and self._imu_t.shape[0] != n:
            self._imu_t = np.zeros(n)
            self._imu_gyro = np.zeros((n, 3))
            self._imu_acc = np.zeros((n, 3))
        sd = d.sensordata
        ga, aa = self._gyro_adr, self._acc_adr
        self._acc_ds = 0.0
        self._acc_dth = 0.0
        for k in range(n):
            t0 = d.time
            self._update_ctrl(t0)
            mujoco.mj_step(m, d)
            # mj_step computed sensors and contacts for the state at t0, before integrating.
            if self.params.record_imu:
                self._imu_t[k] = t0
                self._imu_gyro[k] = sd[ga : ga + 3]
                self._imu_acc[k] = sd[aa : aa + 3]
            self._scan_contacts(t0)
            self._integrate_odometry()
        self._imu_n = n if self.params.record_imu else 0
        # Twist over the whole step() call: one 2 ms step of a quantized encoder is too coarse.
        self._odom_vw = (self._acc_ds / (n * self._dt), self._acc_dth / (n * self._dt))
        return n

    # ------------------------------------------------------------------------------------------
    def _encoders(self) -> list[float]:
        qp = self.data.qpos
        tick = self._tick
        return [math.floor(qp[a] / tick) * tick for a in self._wheel_qadr]

    def _integrate_odometry(self) -> None:
        enc = self._encoders()
        prev = self._enc_prev
        self._enc_prev = enc
        e = self.odom_error
        rl = self._r * (1.0 + e.wheel_scale_error + e.left_scale_error)
        rr = self._r * (1.0 + e.wheel_scale_error + e.right_scale_error)
        dl = rl * ((enc[0] - prev[0]) + (enc[2] - prev[2])) / 2
        dr = rr * ((enc[1] - prev[1]) + (enc[3] - prev[3])) / 2
        ds = (dl + dr) / 2
        dth = (dr - dl) / self._odom_track + e.yaw_rate_bias * self._dt
        # What a wheel odometer reports (the CAN base's 0x311): the same encoder travel, with the
        # yaw-rate bias as the wheel difference that gives it, so both odometries agree.
        bias = e.yaw_rate_bias * self._dt * self._odom_track / 2
        self._wheel_travel[0] += dl - bias
        self._wheel_travel[1] += dr + bias
        o = self._odom
        mid = o[2] + dth / 2
        o[0] += ds * math.cos(mid)
        o[1] += ds * math.sin(mid)
        o[2] = wrap_angle_atan2(o[2] + dth)
        self._acc_ds += ds
        self._acc_dth += dth

    def wheel_travel(self) -> tuple[float, float]:
        """Left and right wheel travel (m) since reset, from the quantized encoders (with odometry errors)."""
        return (self._wheel_travel[0], self._wheel_travel[1])

    def odometry(self) -> Odometry:
        """Wheel-encoder odometry (never ground truth); the twist is averaged over the last ``step``."""
        x, y, yaw = self._odom
        return Odometry(float(self.data.time), x, y, yaw, *self._odom_vw)

    def set_odometry_error(
        self,
        wheel_scale_error: float = 0.0,
        left_scale_error: float = 0.0,
        right_scale_error: float = 0.0,
        yaw_rate_bias: float = 0.0,
    ) -> None:
        """Fault hook: wheel radius errors (fractions) and a yaw-rate bias (rad/s) in the odometry."""
        for name, v in locals().items():
            if name != "self" and not math.isfinite(v):
                raise ValueError(f"World.set_odometry_error: {name} must be finite, got {v!r}")
        self.odom_error = _OdomError(wheel_scale_error, left_scale_error, right_scale_error, yaw_rate_bias)

    # ------------------------------------------------------------------------------------------
    def imu_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ideal IMU samples of the last ``step``: times (n,), gyro (n, 3) rad/s, accel (n, 3) m/s^2.

        In the ``imu`` site frame, one per physics step; a sensor process resamples to 200 Hz.
        """
        n = self._imu_n
        return self._imu_t[:n].copy(), self._imu_gyro[:n].copy(), self._imu_acc[:n].copy()

    # ------------------------------------------------------------------------------------------
    def ground_truth(self) -> GroundTruth:
        d = self.data
        q = self._qadr
        x, y, z = (float(v) for v in d.qpos[q : q + 3])
        qw, qx, qy, qz = (float(v) for v in d.qpos[q + 3 : q + 7])
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
        v = self._vadr
        vx, vy, wz = float(d.qvel[v]), float(d.qvel[v + 1]), float(d.qvel[v + 5])
        c, s = math.cos(yaw), math.sin(yaw)
        return GroundTruth(
            stamp=float(d.time),
            x=x,
            y=y,
            z=z,
            yaw=yaw,
            roll=roll,
            pitch=pitch,
            v=c * vx + s * vy,
            vy=-s * vx + c * vy,
            w=wz,
            quat=(qw, qx, qy, qz),
            dock_pose=self.build.dock_pose,
            docked_pose=self.build.docked_pose(),
        )

    def _planar_speed(self) -> float:
        v = self._vadr
        return math.hypot(float(self.data.qvel[v]), float(self.data.qvel[v + 1]))

    # ------------------------------------------------------------------------------------------
    def _scan_contacts(self, t: float) -> None:
        d = self.data
        con = d.contact
        g = con.geom[: d.ncon]
        dist = con.dist[: d.ncon]
        rob = self._g.robot[g]
        ign = self._g.ignore[g]
        # Exactly one side is the robot, the other is neither floor nor plate, and it really touches.
        sel = (rob[:, 0] ^ rob[:, 1]) & ~(ign[:, 0] | ign[:, 1]) & (dist <= 0.0)
        now: set[int] = set()
        for i in np.flatnonzero(sel):
            other = int(g[i, 1] if rob[i, 0] else g[i, 0])
            now.add(other)
            if self._touching.get(other):
                continue
            speed = self._planar_speed()
            counted = not self._g.dock_body[other] or speed > self.params.dock_bump_speed_mps
            self._touching[other] = counted
            if counted:
                name = self._g.names[other]
                self._collisions.append(
                    Collision(t, name, _category(name), speed, tuple(float(v) for v in con.pos[i]))
                )
                log.debug("collision with %s at t=%.3f (%.2f m/s)", name, t, speed)
        for other in list(self._touching):
            if other not in now:
                del self._touching[other]

    def collisions(self) -> list[Collision]:
        """Collisions so far (each touch recorded once, at its onset), naming what was hit."""
        return list(self._collisions)

    # ------------------------------------------------------------------------------------------
    def docking_state(self) -> DockingState:
        """Plate contacts and the error to the docked pose; success per docs/architecture.md (5 cm, 5 deg)."""
        d = self.data
        tol = self.params.plate_touch_tolerance_m
        touching = {}
        fromto = np.zeros(6)
        for side, (rg, dg) in self._plates.items():
            # Signed distance from the current kinematics (no contact margin needed; see model.py).
            dist = mujoco.mj_geomDistance(self.model, d, rg, dg, 0.05, fromto)
            touching[side] = bool(dist <= tol)
        gt = self.ground_truth()
        dx, dy, dyaw = self.build.docked_pose()
        pos_err = math.hypot(gt.x - dx, gt.y - dy)
        yaw_err = abs(wrap_angle_atan2(gt.yaw - dyaw))
        rel = se2_relative(self.build.dock_pose, (gt.x, gt.y, gt.yaw), wrap=wrap_angle_atan2)
        ok = (
            touching["l"]
            and touching["r"]
            and pos_err <= self.params.dock_position_tolerance_m
            and yaw_err <= self.params.dock_heading_tolerance_rad
        )
        return DockingState(float(d.time), touching, pos_err, yaw_err, rel, bool(ok))

    # ------------------------------------------------------------------------------------------
    def _robot_in_collision(self, data: mujoco.MjData) -> str | None:
        g = data.contact.geom[: data.ncon]
        dist = data.contact.dist[: data.ncon]
        rob = self._g.robot[g]
        ign = self._g.ignore[g]
        sel = (rob[:, 0] ^ rob[:, 1]) & ~(ign[:, 0] | ign[:, 1]) & (dist <= 0.01)
        idx = np.flatnonzero(sel)
        if idx.size == 0:
            return None
        i = idx[0]
        return self._g.names[int(g[i, 1] if rob[i, 0] else g[i, 0])]

    def pose_free(self, pose: Sequence[float], clearance: float = 0.05) -> bool:
        """Is the robot at ``pose`` (x, y, yaw) inside the room and clear of everything?"""
        b = self.build
        x, y, yaw = pose
        hx, hy = self.robot.footprint_half_extents
        fp = Footprint("robot", x, y, yaw, hx, hy)
        if not b.in_room(fp.corners(), margin=clearance):
            return False
        if any(rects_overlap(fp, o, margin=clearance) for o in b.obstacles):
            return False
        scratch = mujoco.MjData(self.model)
        q = self._qadr
        scratch.qpos[q : q + 3] = (x, y, b.ground_height(x, y) + 0.002)
        scratch.qpos[q + 3 : q + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        scratch.mocap_pos[:] = self.data.mocap_pos
        scratch.mocap_quat[:] = self.data.mocap_quat
        mujoco.mj_kinematics(self.model, scratch)
        mujoco.mj_collision(self.model, scratch)
        return self._robot_in_collision(scratch) is None

    def sample_start(
        self,
        start_spec: Any,
        rng: np.random.Generator,
        max_tries: int = 500,
        require_reachable: bool = True,
    ) -> tuple[float, float, float]:
        """Draw a start pose per the scenario's ``robot.start`` (see docs/internals.md conventions).

        ``start_spec`` has ``distance_m``, ``bearing_deg``, ``heading_deg``, each ``[lo, hi]`` or a
        number (a ``cosim.scenario.StartSpec`` or a mapping). Poses outside the room, in collision,
        or (``require_reachable``) cut off from the dock are rejected.
        """
        ranges = {}
        for key in ("distance_m", "bearing_deg", "heading_deg"):
            val = start_spec[key] if isinstance(start_spec, Mapping) else getattr(start_spec, key)
            lo, hi = (val, val) if isinstance(val, (int, float)) else (val[0], val[1])
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(
                    f"sample_start: robot.start.{key} must be [lo, hi] with lo <= hi, got {val!r}"
                )
            ranges[key] = (float(lo), float(hi))
        ox, oy, oyaw = self.build.dock_pose
        for _ in range(max_tries):
            dist = rng.uniform(*ranges["distance_m"])
            bearing = math.radians(rng.uniform(*ranges["bearing_deg"]))
            heading = math.radians(rng.uniform(*ranges["heading_deg"]))
            x = ox + dist * math.cos(oyaw + bearing)
            y = oy + dist * math.sin(oyaw + bearing)
            yaw = wrap_angle_atan2(math.atan2(oy - y, ox - x) + heading)
            # The VPG expert turns in place at the start: the whole turning circle must be free,
            # not only the start footprint (else it starts wedged against a wall).
            if not all(self.pose_free((x, y, yaw + k * math.pi / 6), clearance=0.08) for k in range(12)):
                continue
            if require_reachable and not self.build.reachable((x, y)):
                continue
            return (x, y, yaw)
        raise ValueError(
            f"sample_start: no free start pose in scene '{self.build.scene}' seed {self.build.seed} "
            f"after {max_tries} tries for robot.start {ranges}"
        )

    # ------------------------------------------------------------------------------------------
    # Fault injection
    # ------------------------------------------------------------------------------------------
    def set_light(
        self,
        index: int | None = None,
        intensity: float | None = None,
        color: Sequence[float] | None = None,
        active: bool | None = None,
    ) -> None:
        """Scale a light's (or every light's, ``index=None``) diffuse colour relative to the scene's."""
        m = self.model
        idx = range(m.nlight) if index is None else [index]
        for i in idx:
            if not 0 <= i < m.nlight:
                raise ValueError(f"World.set_light: light index {i} out of range (scene has {m.nlight})")
            col = np.ones(3) if color is None else np.asarray(color, dtype=float)
            if col.shape != (3,) or not np.all(np.isfinite(col)):
                raise ValueError(f"World.set_light: color must be 3 finite numbers, got {color!r}")
            k = 1.0 if intensity is None else float(intensity)
            m.light_diffuse[i] = self._light_base[i] * k * col
            if active is not None:
                m.light_active[i] = bool(active)

    def place_obstacle(
        self,
        name: str,
        x: float,
        y: float,
        yaw: float = 0.0,
        size: Sequence[float] = (0.2, 0.2, 0.3),
        z: float | None = None,
    ) -> None:
        """Move a pre-allocated ``obstacle_i`` / ``occluder_i`` box in (half sizes ``size``).

        ``z`` is the box centre; default: resting on the ground.
        """
        if name not in self._mocap:
            raise ValueError(f"World.place_obstacle: no fault body '{name}' (have {sorted(self._mocap)})")
        hs = np.asarray(size, dtype=float)
        if hs.shape != (3,) or not np.all(hs > 0):
            raise ValueError(f"World.place_obstacle: size must be 3 positive half sizes, got {size!r}")
        mid, gid = self._mocap[name]
        m = self.model
        m.geom_size[gid] = hs
        m.geom_rbound[gid] = float(np.linalg.norm(hs))
        m.geom_aabb[gid] = [0, 0, 0, *hs]
        zc = self.build.ground_height(x, y) + hs[2] if z is None else z
        self.data.mocap_pos[mid] = (x, y, zc)
        self.data.mocap_quat[mid] = (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))

    def hide_obstacle(self, name: str) -> None:
        if name not in self._mocap:
            raise ValueError(f"World.hide_obstacle: no fault body '{name}'")
        mid, _ = self._mocap[name]
        self.data.mocap_pos[mid] = (100.0 + 2 * mid, 100.0, HIDDEN_Z)

    # ------------------------------------------------------------------------------------------
    # State for determinism tests and for sensor processes
    # ------------------------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        out = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, out, spec)
        return out

    def set_state(self, state: np.ndarray) -> None:
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        if state.shape != (mujoco.mj_stateSize(self.model, spec),):
            raise ValueError(f"World.set_state: expected {mujoco.mj_stateSize(self.model, spec)} values")
        mujoco.mj_setState(self.model, self.data, state, spec)
        mujoco.mj_forward(self.model, self.data)

    def render_state(self) -> dict[str, np.ndarray]:
        """Everything a sensor process needs to reproduce the current look (small arrays)."""
        m, d = self.model, self.data
        fg = self._fault_geoms
        return {
            "time": np.array([d.time]),
            "qpos": d.qpos.copy(),
            "mocap_pos": d.mocap_pos.copy(),
            "mocap_quat": d.mocap_quat.copy(),
            "light_diffuse": m.light_diffuse.copy(),
            "light_active": m.light_active.astype(np.uint8),
            "fault_geom_ids": fg.copy(),
            "fault_geom_size": m.geom_size[fg].copy(),
        }

    @staticmethod
    def apply_render_state(
        model: mujoco.MjModel, data: mujoco.MjData, state: Mapping[str, np.ndarray]
    ) -> None:
        """Apply :meth:`render_state` output to another process's copy of the same scene."""
        if state["qpos"].shape != data.qpos.shape:
            raise ValueError(
                f"apply_render_state: qpos has {state['qpos'].shape[0]} values, "
                f"model has {data.qpos.shape[0]} (was the same scene built?)"
            )
        data.time = float(state["time"][0])
        data.qpos[:] = state["qpos"]
        data.mocap_pos[:] = state["mocap_pos"]
        data.mocap_quat[:] = state["mocap_quat"]
        model.light_diffuse[:] = state["light_diffuse"]
        model.light_active[:] = state["light_active"].astype(bool)
        fg = np.asarray(state["fault_geom_ids"], dtype=int)
        hs = np.asarray(state["fault_geom_size"])
        model.geom_size[fg] = hs
        model.geom_rbound[fg] = np.linalg.norm(hs, axis=1)
        model.geom_aabb[fg, 3:] = hs
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_camlight(model, data)


# ------------------------------------------------------------------------------------------------
def measure_effective_track_factor(wheel_speed_radps: float = 2.4, seconds: float = 3.0) -> float:
    """Effective / geometric track for an in-place turn on the flat test floor.

    Drives the wheels at +-``wheel_speed_radps`` (actuators directly, no firmware), then compares the
    measured wheel-speed difference with the yaw rate: factor = r (w_R - w_L) / (B w_z).
    """
    build = build_scene("empty", 0, {"textures": False, "lighting": False, "clutter": 0})
    world = World(build, WorldParams(record_imu=False))
    world.reset((2.0, 2.0, 0.0))
    m, d = world.model, world.data
    n_settle = int(0.3 / world.timestep)
    for _ in range(n_settle):
        mujoco.mj_step(m, d)
    sign = np.array([-1.0, 1.0, -1.0, 1.0])
    yaws, diffs = [], []
    n = int(seconds / world.timestep)
    for k in range(n):
        # Ramp the wheel speeds over 0.5 s so that the tyres do not break loose at the start.
        d.ctrl[world._act] = sign * wheel_speed_radps * min(1.0, k * world.timestep / 0.5)
        mujoco.mj_step(m, d)
        if k > n // 2:
            wv = d.qvel[world._wheel_vadr]
            diffs.append(((wv[1] + wv[3]) - (wv[0] + wv[2])) / 2)
            yaws.append(d.qvel[world._vadr + 5])
    p = build.robot
    return float(p.wheels_radius_m * np.mean(diffs) / (p.wheels_track_m * np.mean(yaws)))


__all__ = [
    "Collision",
    "DockingState",
    "GroundTruth",
    "Odometry",
    "World",
    "WorldParams",
    "measure_effective_track_factor",
]
