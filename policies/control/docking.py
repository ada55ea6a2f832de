"""Docking state machine, shaped like Nav2's docking server (opennav_docking), without transport.

Phases: ``idle -> [acquiring ->] waiting_for_plan -> approach -> final_alignment -> docked | failed``,
plus ``backing_off`` between a recoverable failure and the re-plan, and ``undocking -> undocked``
(an ``undock`` request: straight back out ``undock_distance_m``, Nav2's UndockRobot). Each phase
has a timeout, and following a plan a stall watchdog (``stall_s``: no motion for that long is a ``timeout``);
recoverable failures (``timeout``, ``collision_risk``, ``lost_dock``, ``no_contact``) are
retried at most ``max_retries`` times by backing straight off to a staging pose
``backoff_distance_m`` behind the robot and asking the policy for a new plan (the status'
``plan_request`` counter increments). Failures are typed (:class:`Failure`); their string
values are the ``failure`` codes of the run report, and :data:`NAV2_ERROR_CODES` maps them to
the ``DockRobot`` action's error codes for a ROS 2 bridge.

``acquiring`` (``DockingParams.acquire``, set for every perception policy): a camera policy starts
blind when the dock is out of view, so the robot first rotates in place, on start and again after
every back-off (after standing still for
``acquire_look_s`` so that a dock already in view is reported before anything moves) until the policy
reports the dock in view (``dock_visible`` true) or sends a plan; at most ``acquire_turn_rad`` (one
full turn) and ``acquire_timeout_s``, then the typed failure ``dock_not_found``. The expert reads the
dock pose and never needs it.

Why a pure class: ``update(now, inputs) -> (cmd, status)`` is a function of its inputs and
its own state, so every path (timeouts, retries, cancel, stale inputs) is unit-testable with a
simulated clock, and the controller node only moves messages in and out. The command is
exactly ``(0.0, 0.0)`` in every phase that does not drive and in the update that leaves a
driving phase, whatever the reason (zero velocity on every exit path).

At the plan's end without charging contact the robot creeps on along the plan's final heading for
at most ``contact_seek_m`` (``seeking_contact``), as Nav2 aims its approach beyond the dock: a
perceived dock pose a few centimetres long must not leave the robot short of the plates.

With ``DockingParams.seat`` (perception policies) the first charging contact starts ``seating``:
the robot pivots, pushing gently, one way and back until the charger drops out at each edge of its
band, and settles in the middle before it reports docked. A dock heading perceived 2 deg off
otherwise makes contact at the band's edge, where the springs push the robot back out of it.

Plans arrive in the robot frame at planning time together with the odometry pose at that
time (``Plan.origin_odom``); they are tracked in the odometry frame by the DWA controller.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from bridge.geometry import poses_from_frame, se2_relative, wrap_angle_exact
from policies.control.dwa import BoxRegion, DwaController, DwaParams, footprint_distance

log = logging.getLogger(__name__)


class Phase(str, Enum):
    IDLE = "idle"
    ACQUIRING = "acquiring"
    WAITING_FOR_PLAN = "waiting_for_plan"
    APPROACH = "approach"
    FINAL_ALIGNMENT = "final_alignment"
    BACKING_OFF = "backing_off"
    DOCKED = "docked"
    FAILED = "failed"
    UNDOCKING = "undocking"
    UNDOCKED = "undocked"


class Failure(str, Enum):
    TIMEOUT = "timeout"
    NO_PLAN = "no_plan"
    INVALID_PLAN = "invalid_plan"
    COLLISION_RISK = "collision_risk"
    LOST_DOCK = "lost_dock"
    NO_CONTACT = "no_contact"
    CANCELLED = "cancelled"
    STALE_INPUTS = "stale_inputs"
    POLICY_LOST = "policy_lost"
    DOCK_NOT_FOUND = "dock_not_found"


RETRYABLE = frozenset({Failure.TIMEOUT, Failure.COLLISION_RISK, Failure.LOST_DOCK, Failure.NO_CONTACT})

NAV2_ERROR_CODES: dict[Failure | None, int] = {
    None: 0,  # NONE
    Failure.NO_PLAN: 904,  # FAILED_TO_DETECT_DOCK
    Failure.DOCK_NOT_FOUND: 904,  # FAILED_TO_DETECT_DOCK
    Failure.INVALID_PLAN: 902,  # DOCK_NOT_VALID
    Failure.LOST_DOCK: 904,  # FAILED_TO_DETECT_DOCK
    Failure.COLLISION_RISK: 905,  # FAILED_TO_CONTROL
    Failure.TIMEOUT: 905,  # FAILED_TO_CONTROL
    Failure.NO_CONTACT: 906,  # FAILED_TO_CHARGE
    Failure.STALE_INPUTS: 999,  # UNKNOWN
    Failure.POLICY_LOST: 904,  # FAILED_TO_DETECT_DOCK: the perception side is gone
    Failure.CANCELLED: 999,  # (Nav2 reports CANCELED as the goal status, not an error code)
}
"""Nav2 ``nav2_msgs/action/DockRobot`` error codes for each failure."""

ACTIVE = (
    Phase.ACQUIRING,
    Phase.WAITING_FOR_PLAN,
    Phase.APPROACH,
    Phase.FINAL_ALIGNMENT,
    Phase.BACKING_OFF,
)
DRIVING = (Phase.ACQUIRING, Phase.APPROACH, Phase.FINAL_ALIGNMENT, Phase.BACKING_OFF, Phase.UNDOCKING)


@dataclass(frozen=True)
class DockingParams:
    """Timeouts, retries and geometry. Times in seconds of ``now`` (sim or robot time)."""

    timeout_waiting_s: float = 10.0
    timeout_approach_s: float = 90.0
    timeout_final_s: float = 30.0
    timeout_backoff_s: float = 15.0
    undock_distance_m: float = 0.5
    """Undocking (``undock`` request): back straight out of the dock this far, then ``undocked``."""
    timeout_undock_s: float = 15.0
    max_retries: int = 2
    backoff_distance_m: float = 0.4
    backoff_speed: float = 0.1
    stale_fail_s: float = 2.0
    blocked_fail_s: float = 4.0
    lost_dock_s: float = 3.0
    contact_wait_s: float = 2.0
    contact_seek_m: float = 0.25
    """At the plan's end without charging contact, creep on along the plan's final heading this far
    looking for it (0: stop at the end). A perceived dock pose is rarely exact along the approach
    axis; Nav2's docking server projects its approach target 0.25 m beyond the dock for the same
    reason. Only the dock is ignored meanwhile: any other obstacle ahead stops the creep."""
    contact_seek_speed: float = 0.04
    """Creep speed (m/s): below the world's dock bump limit, and the charger's springs absorb it."""
    contact_push_s: float = 0.6
    contact_push_speed: float = 0.02
    seat: bool = False
    """Seat the contacts before reporting docked (perception policies): at the first charging
    contact, pivot one way and back while pushing (``seating``) to find the headings at which the
    charger drops out, then settle on the middle of that band. Why: the charger conducts across a
    band only a few degrees wide (the plates' spring travel over their spacing: 5 mm over 12 cm is
    +-2.4 deg), so a perceived dock heading 2 deg off makes contact at the band's edge, and the
    springs push the robot back out of it once it stops. The expert, on the true dock pose, arrives
    square and does without."""
    seat_rate_rad_s: float = 0.08
    """Pivot rate while seating (4.6 deg/s: the band is crossed in about a second)."""
    seat_sweep_rad: float = math.radians(8.0)
    """Largest pivot from where contact was first made, each way, before the sweep turns back."""
    seat_tolerance_rad: float = math.radians(0.3)
    """How close to the band's middle the robot settles."""
    seat_timeout_s: float = 15.0
    seat_debounce_s: float = 0.15
    """The charger counts as dropped out only after this long without contact: at the band's edge
    the springs chatter, and an edge found on one dropped sample is no edge."""
    final_alignment_dist_m: float = 0.7
    dock_ignore_dist_m: float = 1.2
    dock_region_near_m: float = 0.12
    """How far in front of the expected dock face (the plan's end) the ignored dock box begins.
    Plan and odometry errors of a few centimetres must not turn the dock into an obstacle the robot
    slows down for in its last centimetres; a perceived plan can end 10 cm or more too deep, and the
    face the robot must touch then stands in front of the box (perception policies: 0.25)."""
    dock_region_side_m: float = 0.05
    """Margin of the ignored dock box beyond the dock's half width on each side (perception
    policies: 0.1, for a plan that ends a few centimetres to one side of the dock)."""
    stall_s: float = 6.0
    """Following the plan, the robot has neither moved ``stall_move_m`` nor turned
    ``stall_turn_rad`` for this long: a ``timeout`` (retried from a back-off) instead of creeping
    on until the phase's limit. A dynamic window that scores every arc near an obstacle worse than
    standing still picks a crawl that is neither progress nor "blocked". 0: off."""
    stall_move_m: float = 0.02
    stall_turn_rad: float = math.radians(2.0)
    contact_offset_m: float = 0.35
    dock_depth_m: float = 0.4
    dock_width_m: float = 0.6
    # On hardware docking succeeds only on the charger's contact signal: with this set, reaching
    # the docked pose with no contact report at all (no battery_state) fails as no_contact after
    # contact_wait_s instead of being reported docked, so a blind approach is never "docked".
    require_contact: bool = False
    acquire: bool = False
    """Rotate in place until the policy sees the dock before waiting for a plan (perception policies)."""
    acquire_look_s: float = 0.6
    """Stand still this long first: a dock already in view is reported within a few camera frames."""
    acquire_rate_rad_s: float = 0.35
    """Turn rate while searching: at 10-15 camera frames/s the view moves 1.3-2 deg a frame, so a
    tag or the dock's plates are not smeared by motion blur and stay in view for several frames."""
    acquire_turn_rad: float = 2 * math.pi
    """How far to turn (one full turn) before giving up with ``dock_not_found``."""
    acquire_timeout_s: float = 30.0
    """Time limit of the search (a full turn at the rate takes 18 s plus acceleration)."""
    dwa: DwaParams = field(default_factory=DwaParams)


@dataclass
class Plan:
    """A plan as published: poses in the robot frame at planning time, plus that frame in odom."""

    xy: np.ndarray
    yaw: np.ndarray
    origin_odom: tuple[float, float, float]
    plan_id: int = 0


@dataclass
class _Seating:
    """Progress of the ``seating`` mode (:meth:`DockingStateMachine._seat_contacts`)."""

    t0: float
    start_yaw: float
    direction: float  # +1 / -1: the first sweep's turn direction
    stage: str = "sweep"  # sweep -> sweep_back -> center -> push
    edges: list[float] = field(default_factory=list)  # headings (relative to start_yaw) where contact dropped
    contact_again: bool = False
    push_t0: float = 0.0
    off_since: float | None = None  # when the charger last stopped conducting (None: conducting)
    off_rel: float = 0.0  # the heading then

    def dropped(self, now: float, contact: bool | None, rel: float, debounce_s: float) -> float | None:
        """The heading at which the charger dropped out, once it has been out ``debounce_s``."""
        if contact:
            self.off_since = None
            return None
        if self.off_since is None:
            self.off_since, self.off_rel = now, rel
        return self.off_rel if now - self.off_since >= debounce_s else None


@dataclass
class DockingInputs:
    """One update's inputs; ``None`` means absent or stale (the node applies staleness limits)."""

    pose: tuple[float, float, float] | None = None
    velocity: tuple[float, float] | None = None
    obstacles_xy: np.ndarray | None = None
    plan: Plan | None = None
    start: bool = False
    cancel: bool = False
    undock: bool = False
    dock_visible: bool | None = None
    contact: bool | None = None
    policy_failure: str | None = None
    # False: the policy stopped talking (dead or hung) beyond the node's limit; None: not watched.
    policy_alive: bool | None = None


@dataclass
class DockingStatus:
    phase: str
    failure: str | None
    retries: int
    phase_time_s: float
    plan_request: int
    plan_id: int | None
    controller_mode: str | None
    detail: str
    nav2_error_code: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class DockingStateMachine:
    """See the module docstring. Not thread-safe; call from one node's step."""

    def __init__(self, params: DockingParams | None = None) -> None:
        self.params = params or DockingParams()
        self.controller = DwaController(self.params.dwa)
        self.phase = Phase.IDLE
        self.failure: Failure | None = None
        self.retries = 0
        self.plan_request = 0
        self.detail = ""
        self._phase_t0 = 0.0
        self._last_now: float | None = None
        self._plan_xy: np.ndarray | None = None
        self._plan_yaw: np.ndarray | None = None
        self._plan_id: int | None = None
        self._stale_since: float | None = None
        self._blocked_since: float | None = None
        self._lost_since: float | None = None
        self._goal_since: float | None = None
        self._seek_from: tuple[float, float] | None = None  # where the contact seek began
        self._seek_t0 = 0.0
        self._contact_since: float | None = None
        self._backoff_from: tuple[float, float] | None = None
        self._undock_from: tuple[float, float] | None = None  # where undocking began
        self._pending: Failure | None = None
        self._mode: str | None = None
        self._turned_rad = 0.0
        self._last_yaw: float | None = None
        self._seating: _Seating | None = None
        self._last_w = 0.0  # the last angular command: the first seating sweep turns on that way
        self._still_since: float | None = None  # stall watchdog: since when, and from where
        self._still_pose: tuple[float, float, float] | None = None

    # ------------------------------------------------------------------ transitions
    def _enter(self, now: float, phase: Phase, detail: str = "") -> None:
        if phase != self.phase:
            log.info("docking: %s -> %s %s", self.phase.value, phase.value, detail)
        self.phase = phase
        self._phase_t0 = now
        self._blocked_since = self._lost_since = self._goal_since = None
        self._still_since = self._still_pose = None
        self._seek_from = None
        self._seating = None
        if detail:
            self.detail = detail

    def _fail(self, now: float, failure: Failure, detail: str, pose) -> None:
        if failure in RETRYABLE and self.retries < self.params.max_retries and pose is not None:
            self._pending = failure
            self._backoff_from = (pose[0], pose[1])
            self._enter(now, Phase.BACKING_OFF, f"{failure.value}: {detail}; backing off")
            return
        self.failure = failure
        self._enter(now, Phase.FAILED, f"{failure.value}: {detail}")

    def _start(self, now: float) -> None:
        self.failure = None
        self.retries = 0
        self._pending = None
        self._plan_xy = self._plan_yaw = None
        self._plan_id = None
        self.controller.reset()
        self.plan_request += 1
        if self.params.acquire:
            self._turned_rad, self._last_yaw = 0.0, None
            self._enter(now, Phase.ACQUIRING, "start requested; looking for the dock")
        else:
            self._enter(now, Phase.WAITING_FOR_PLAN, "start requested")

    def _accept_plan(self, plan: Plan) -> str | None:
        xy = np.asarray(plan.xy, dtype=np.float64)
        yaw = np.asarray(plan.yaw, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or yaw.shape != (len(xy),) or len(xy) < 2:
            return f"plan {plan.plan_id}: need xy (L>=2, 2) and yaw (L,), got {xy.shape}, {yaw.shape}"
        if not (
            np.all(np.isfinite(xy)) and np.all(np.isfinite(yaw)) and np.all(np.isfinite(plan.origin_odom))
        ):
            return f"plan {plan.plan_id}: non-finite values"
        self._plan_xy, self._plan_yaw = poses_from_frame(plan.origin_odom, xy, yaw)
        self._plan_id = plan.plan_id
        self._seek_from = self._goal_since = None  # a new plan has a new end
        self._still_since = self._still_pose = None
        return None

    # ------------------------------------------------------------------ main entry
    def update(self, now: float, inputs: DockingInputs) -> tuple[tuple[float, float], DockingStatus]:
        """Advance the machine to time ``now``; returns the velocity command and the status."""
        if not math.isfinite(now):
            raise ValueError(f"DockingStateMachine.update: now must be finite, got {now!r}")
        if self._last_now is not None and now < self._last_now:
            log.warning(
                "docking: time went backwards (%.3f -> %.3f); restarting phase timers", self._last_now, now
            )
            self._phase_t0 = now
            self._stale_since = self._blocked_since = self._lost_since = self._goal_since = None
        self._last_now = now
        cmd = self._update(now, inputs)
        if self.phase not in DRIVING:
            cmd = (0.0, 0.0)
        self._last_w = cmd[1]
        return cmd, self.status(now)

    def _update(self, now: float, inp: DockingInputs) -> tuple[float, float]:
        self._mode = None
        if self._handle_requests(now, inp) or self._inputs_stale(now, inp):
            return 0.0, 0.0
        pose, vel = inp.pose, inp.velocity
        elapsed = now - self._phase_t0
        # One handler per phase. A phase change falls through to the next phase's handler in
        # the same step (a plan that arrives while acquiring is accepted and driven at once).
        if self.phase == Phase.ACQUIRING:
            if inp.plan is None:
                return self._acquire(now, pose, inp, elapsed)
            # A plan means the policy has found the dock: take it as in waiting_for_plan.
            self._enter(now, Phase.WAITING_FOR_PLAN, "dock in view (plan received)")
            elapsed = 0.0
        if self.phase == Phase.WAITING_FOR_PLAN:
            if not self._wait_for_plan(now, inp, elapsed):
                return 0.0, 0.0
            elapsed = 0.0
        if self.phase == Phase.BACKING_OFF:
            return self._back_off(now, pose, vel, inp.obstacles_xy, elapsed)
        if self.phase == Phase.UNDOCKING:
            return self._undock(now, pose, vel, elapsed)
        return self._follow_plan(now, inp, pose, vel, elapsed)  # APPROACH / FINAL_ALIGNMENT

    def _undock(self, now: float, pose, vel, elapsed: float) -> tuple[float, float]:
        """undocking: straight back out along the robot's heading (it came in forward), then stop."""
        p = self.params
        if self._undock_from is None:
            self._undock_from = (pose[0], pose[1])
        out = math.hypot(pose[0] - self._undock_from[0], pose[1] - self._undock_from[1])
        if out >= p.undock_distance_m - 1e-3:
            self._enter(now, Phase.UNDOCKED, f"undocked ({out:.2f} m out)")
            return 0.0, 0.0
        if elapsed > p.timeout_undock_s:
            self.failure = Failure.TIMEOUT  # not retried: there is no plan to retry
            why = f"timeout: undocking, {out:.2f} m out in {p.timeout_undock_s:.0f} s"
            self._enter(now, Phase.FAILED, why)
            return 0.0, 0.0
        self._mode = "undocking"
        dt = p.dwa.control_period_s
        return max(-p.backoff_speed, vel[0] - p.dwa.acc_lin * dt), 0.0

    def _handle_requests(self, now: float, inp: DockingInputs) -> bool:
        """Start, undock, cancel and a silent policy; True when this step ends with a stop."""
        if inp.undock and self.phase not in (*ACTIVE, Phase.UNDOCKING):
            self.failure, self.retries, self._undock_from = None, 0, None
            how = f"undock requested; backing {self.params.undock_distance_m:g} m out"
            self._enter(now, Phase.UNDOCKING, how)
        elif inp.undock:
            log.info("docking: undock ignored, %s", self.phase.value)
        if self.phase == Phase.UNDOCKING:
            if inp.cancel:
                self.failure = Failure.CANCELLED
                self._enter(now, Phase.FAILED, "cancelled by request")
                return True
            return False  # undocking needs no policy
        if inp.start and (inp.cancel is False) and self.phase not in ACTIVE:
            self._start(now)
        elif inp.start and self.phase in ACTIVE:
            log.info("docking: start ignored, already %s", self.phase.value)
        if inp.cancel and self.phase in ACTIVE:
            self.failure = Failure.CANCELLED
            self._enter(now, Phase.FAILED, "cancelled by request")
            return True
        if self.phase not in ACTIVE:
            return True
        if inp.policy_alive is False:
            # Not retryable: backing off and asking a dead policy for a new plan cannot help, and
            # driving on along the last plan would be an approach without perception.
            self.failure = Failure.POLICY_LOST
            self._enter(now, Phase.FAILED, "policy_lost: the policy went silent during docking")
            return True
        return False

    def _inputs_stale(self, now: float, inp: DockingInputs) -> bool:
        """Staleness: stop at once (True), fail if it lasts."""
        need_obstacles = self.phase in DRIVING
        stale = inp.pose is None or inp.velocity is None or (need_obstacles and inp.obstacles_xy is None)
        if stale:
            if self._stale_since is None:
                self._stale_since = now
            if now - self._stale_since > self.params.stale_fail_s:
                what = "odometry" if inp.pose is None or inp.velocity is None else "lidar"
                self.failure = Failure.STALE_INPUTS
                self._enter(
                    now, Phase.FAILED, f"stale_inputs: {what} silent for {now - self._stale_since:.1f} s"
                )
            return True
        self._stale_since = None
        return False

    def _wait_for_plan(self, now: float, inp: DockingInputs, elapsed: float) -> bool:
        """waiting_for_plan: True when a plan was accepted (now approaching), else stand still."""
        p = self.params
        if inp.plan is not None:
            err = self._accept_plan(inp.plan)
            if err is not None:
                self.failure = Failure.INVALID_PLAN
                self._enter(now, Phase.FAILED, f"invalid_plan: {err}")
                return False
            self.controller.reset()
            self._enter(now, Phase.APPROACH, f"plan {inp.plan.plan_id} accepted")
            return True
        if elapsed > p.timeout_waiting_s:
            why = f" (policy: {inp.policy_failure})" if inp.policy_failure else ""
            self.failure = Failure.NO_PLAN
            self._enter(now, Phase.FAILED, f"no_plan: none within {p.timeout_waiting_s:.0f} s{why}")
        return False

    def _follow_plan(self, now: float, inp: DockingInputs, pose, vel, elapsed: float) -> tuple[float, float]:
        """approach and final_alignment: track the plan with DWA until docked, or fail."""
        p = self.params
        if inp.plan is not None and self.phase in (Phase.APPROACH, Phase.FINAL_ALIGNMENT):
            err = self._accept_plan(inp.plan)  # re-detection / re-planning while approaching
            if err is not None:
                log.warning("docking: ignoring re-plan: %s", err)
        if self._approach_failed(now, inp, pose, elapsed):
            return 0.0, 0.0
        if self.phase == Phase.FINAL_ALIGNMENT and (self._seating is not None or (inp.contact and p.seat)):
            return self._seat_contacts(now, inp, pose)
        if inp.contact and self.phase == Phase.FINAL_ALIGNMENT:
            # The charger reports contact (both plates): push gently for a moment so the spring
            # contacts seat and square the robot up, then stop: docked.
            self._contact_since = now if self._contact_since is None else self._contact_since
            if now - self._contact_since >= p.contact_push_s:
                self._enter(now, Phase.DOCKED, "docked (charging contact)")
                return 0.0, 0.0
            return p.contact_push_speed, 0.0
        self._contact_since = None
        assert self._plan_xy is not None and self._plan_yaw is not None
        remaining_before = self.controller.remaining_translation_m()
        ignore = self._dock_region(pose) if remaining_before <= p.dock_ignore_dist_m else None
        v, w, info = self.controller.compute(
            pose, vel, self._plan_xy, self._plan_yaw, inp.obstacles_xy, ignore
        )
        self._mode = info.get("mode")
        if info["goal_reached"]:
            if inp.contact is False or (inp.contact is None and p.require_contact):
                # Creep only while a charger signal exists: blind (no battery_state at all), the
                # robot would push on into the dock with nothing to stop it.
                return self._seek_contact(now, pose, vel, inp.obstacles_xy, creep=inp.contact is False)
            self._enter(now, Phase.DOCKED, "docked")
            return 0.0, 0.0
        if info["blocked"]:
            self._blocked_since = now if self._blocked_since is None else self._blocked_since
            if now - self._blocked_since > p.blocked_fail_s:
                self._fail(now, Failure.COLLISION_RISK, f"blocked for {p.blocked_fail_s:.0f} s", pose)
                return 0.0, 0.0
        else:
            self._blocked_since = None
        if self._stalled(now, pose):
            self._fail(now, Failure.TIMEOUT, f"no progress along the plan for {p.stall_s:.0f} s", pose)
            return 0.0, 0.0
        if self.phase == Phase.APPROACH and info["remaining_m"] <= p.final_alignment_dist_m:
            self._enter(now, Phase.FINAL_ALIGNMENT, "final alignment")
        return v, w

    def _stalled(self, now: float, pose) -> bool:
        """Stall watchdog (``stall_s``): True once the robot has stood still that long."""
        p = self.params
        if p.stall_s <= 0:
            return False
        anchor = self._still_pose
        if (
            anchor is None
            or math.hypot(pose[0] - anchor[0], pose[1] - anchor[1]) >= p.stall_move_m
            or abs(wrap_angle_exact(pose[2] - anchor[2])) >= p.stall_turn_rad
        ):
            self._still_since, self._still_pose = now, (pose[0], pose[1], pose[2])
            return False
        return now - self._still_since > p.stall_s

    def _seek_contact(self, now: float, pose, vel, obstacles, creep: bool) -> tuple[float, float]:
        """At the plan's end with no contact: creep on along the final heading (``contact_seek_m``),
        then wait ``contact_wait_s`` for the charger and fail as ``no_contact``.

        Contact, when it comes, is handled by the caller's contact branch (push, then docked).
        """
        p = self.params
        if self._seek_from is None:
            self._seek_from, self._seek_t0 = (pose[0], pose[1]), now
        travelled = math.hypot(pose[0] - self._seek_from[0], pose[1] - self._seek_from[1])
        # Time bound: pressed against the housing the robot stops advancing while its wheels slip.
        seeking = (
            creep
            and travelled < p.contact_seek_m
            and now - self._seek_t0 <= 2.0 * p.contact_seek_m / max(p.contact_seek_speed, 1e-6)
            and not self._seek_blocked(pose, obstacles)
        )
        if seeking:
            self._mode = "seeking_contact"
            dt = p.dwa.control_period_s
            v = min(p.contact_seek_speed, max(vel[0], 0.0) + p.dwa.acc_lin * dt)
            # Hold the plan's final heading (a proportional turn, capped like the final straight's).
            err = wrap_angle_exact(float(self._plan_yaw[-1]) - pose[2])
            w = max(-0.2, min(0.2, 1.5 * err))
            return v, w
        self._goal_since = now if self._goal_since is None else self._goal_since
        if now - self._goal_since > p.contact_wait_s:
            how = f" after creeping {travelled:.2f} m" if travelled > 0.005 else ""
            self._fail(now, Failure.NO_CONTACT, f"at the docked pose but no charging contact{how}", pose)
        return 0.0, 0.0

    def _seat_contacts(self, now: float, inp: DockingInputs, pose) -> tuple[float, float]:
        """``seating`` (``DockingParams.seat``): find the charging band's edges, settle in its middle.

        Stages, all pushing gently forward so the plates stay pressed: ``sweep`` pivots on (the way
        the robot was last turning) until the charger drops out, the first edge; ``sweep_back``
        pivots the other way through the band until it drops out again, the second edge;
        ``center`` turns back to the middle of the two; ``push`` holds ``contact_push_s``, then
        docked if the charger conducts, else ``no_contact`` (retried from a back-off). Each sweep
        is bounded by ``seat_sweep_rad`` (an edge not found there counts as found at the bound),
        the whole by ``seat_timeout_s``. The charger counts as dropped out after ``seat_debounce_s``
        without contact, at the heading where it first went quiet (the springs chatter at an edge).
        """
        p = self.params
        s = self._seating
        if s is None:
            s = self._seating = _Seating(
                t0=now, start_yaw=pose[2], direction=-1.0 if self._last_w < 0 else 1.0
            )
            log.info("docking: charging contact; seating (first sweep %+.0f)", s.direction)
        self._mode = "seating"
        rel = wrap_angle_exact(pose[2] - s.start_yaw)  # heading relative to the first contact
        if now - s.t0 > p.seat_timeout_s:
            return self._seated(now, inp, pose, f"seating exceeded {p.seat_timeout_s:.0f} s")
        if s.stage == "sweep":
            edge = s.dropped(now, inp.contact, rel, p.seat_debounce_s)
            if edge is None and abs(rel) < p.seat_sweep_rad:
                return p.contact_push_speed, s.direction * p.seat_rate_rad_s
            s.edges.append(rel if edge is None else edge)
            s.stage, s.contact_again, s.off_since = "sweep_back", False, None
        if s.stage == "sweep_back":
            s.contact_again = s.contact_again or bool(inp.contact)
            edge = s.dropped(now, inp.contact, rel, p.seat_debounce_s) if s.contact_again else None
            if edge is None and abs(rel - s.edges[0]) < 2.0 * p.seat_sweep_rad:
                return p.contact_push_speed, -s.direction * p.seat_rate_rad_s
            s.edges.append(rel if edge is None else edge)
            s.stage = "center"
        if s.stage == "center":
            err = 0.5 * (s.edges[0] + s.edges[1]) - rel
            if abs(err) > p.seat_tolerance_rad:
                w = max(-p.seat_rate_rad_s, min(p.seat_rate_rad_s, 2.0 * err))
                return p.contact_push_speed, w
            s.stage, s.push_t0 = "push", now
        if now - s.push_t0 < p.contact_push_s:
            return p.contact_push_speed, 0.0
        width = math.degrees(abs(s.edges[1] - s.edges[0]))
        return self._seated(now, inp, pose, f"band {width:.1f} deg wide")

    def _seated(self, now: float, inp: DockingInputs, pose, how: str) -> tuple[float, float]:
        if inp.contact:
            self._enter(now, Phase.DOCKED, f"docked (charging contact, seated: {how})")
        else:
            self._fail(now, Failure.NO_CONTACT, f"charging contact lost while seating ({how})", pose)
        return 0.0, 0.0

    def _seek_blocked(self, pose, obstacles) -> bool:
        """An obstacle other than the dock within the clearance margin of the next few centimetres."""
        if obstacles is None or not len(obstacles):
            return False
        p = self.params
        pts = np.asarray(obstacles, dtype=np.float64)[:, :2]
        pts = pts[~self._dock_region(pose).contains(pts)]
        if not len(pts):
            return False
        probe = np.array([[d, 0.0, 0.0] for d in (0.02, 0.04, 0.06)])
        return float(footprint_distance(pts, probe, p.dwa).min()) <= p.dwa.clearance_margin_m

    def _approach_failed(self, now: float, inp: DockingInputs, pose, elapsed: float) -> bool:
        """The phase's time limit and, while approaching, the dock lost from view; True on failure."""
        p = self.params
        timeout = p.timeout_approach_s if self.phase == Phase.APPROACH else p.timeout_final_s
        if elapsed > timeout:
            self._fail(now, Failure.TIMEOUT, f"{self.phase.value} exceeded {timeout:.0f} s", pose)
            return True
        # The camera loses the tag in the last decimetres (too close): only the approach needs it.
        if inp.dock_visible is False and self.phase == Phase.APPROACH:
            self._lost_since = now if self._lost_since is None else self._lost_since
            if now - self._lost_since > p.lost_dock_s:
                why = f" ({inp.policy_failure})" if inp.policy_failure else ""
                self._fail(now, Failure.LOST_DOCK, f"dock not seen for {p.lost_dock_s:.0f} s{why}", pose)
                return True
        else:
            self._lost_since = None
        return False

    def _acquire(self, now: float, pose, inp: DockingInputs, elapsed: float) -> tuple[float, float]:
        """Rotate in place until the policy reports the dock in view; bounded by turn and time."""
        p = self.params
        if self._last_yaw is not None:
            self._turned_rad += abs(wrap_angle_exact(pose[2] - self._last_yaw))
        self._last_yaw = pose[2]
        if inp.dock_visible is True:
            self._enter(
                now,
                Phase.WAITING_FOR_PLAN,
                f"dock in view after turning {math.degrees(self._turned_rad):.0f} deg",
            )
            return 0.0, 0.0
        if self._turned_rad >= p.acquire_turn_rad or elapsed > p.acquire_timeout_s:
            why = f" (policy: {inp.policy_failure})" if inp.policy_failure else ""
            self.failure = Failure.DOCK_NOT_FOUND
            self._enter(
                now,
                Phase.FAILED,
                f"dock_not_found: not in view after turning {math.degrees(self._turned_rad):.0f} deg "
                f"in {elapsed:.1f} s{why}",
            )
            return 0.0, 0.0
        if elapsed < p.acquire_look_s:
            return 0.0, 0.0
        if inp.obstacles_xy is not None and len(inp.obstacles_xy):
            # Turning sweeps the footprint's corners: stop where the next few degrees would touch.
            pts = np.asarray(inp.obstacles_xy, dtype=np.float64)[:, :2]
            probe = np.array([[0.0, 0.0, a] for a in (0.05, 0.1, 0.15)])
            if float(footprint_distance(pts, probe, p.dwa).min()) <= p.dwa.clearance_margin_m:
                self._blocked_since = now if self._blocked_since is None else self._blocked_since
                if now - self._blocked_since > p.blocked_fail_s:
                    self._fail(
                        now, Failure.COLLISION_RISK, "turning in place to find the dock is blocked", pose
                    )
                return 0.0, 0.0
        self._blocked_since = None
        self._mode = "acquiring"
        return 0.0, self._ramped_turn_rate(inp.velocity)

    def _ramped_turn_rate(self, velocity: tuple[float, float] | None) -> float:
        """The search rate, reached within the controller's angular acceleration limit."""
        p = self.params
        w_now = velocity[1] if velocity is not None else 0.0
        return min(p.acquire_rate_rad_s, max(0.0, w_now) + p.dwa.acc_ang * p.dwa.control_period_s)

    def _dock_region(self, pose) -> BoxRegion:
        """The dock, as a box in base_link, located from the plan's last pose (the docked pose)."""
        p = self.params
        gx, gy, gth = float(self._plan_xy[-1, 0]), float(self._plan_xy[-1, 1]), float(self._plan_yaw[-1])
        front = p.dwa.footprint_length_m / 2 + p.dwa.footprint_offset_x_m
        near, far = front - p.dock_region_near_m, p.contact_offset_m + p.dock_depth_m
        mid = 0.5 * (near + far)
        cx, cy = gx + mid * math.cos(gth), gy + mid * math.sin(gth)
        bx, by, byaw = se2_relative(pose, (cx, cy, gth))
        return BoxRegion(
            cx=bx,
            cy=by,
            yaw=byaw,
            half_length=0.5 * (far - near),
            half_width=0.5 * p.dock_width_m + p.dock_region_side_m,
        )

    def _back_off(self, now, pose, vel, obstacles, elapsed) -> tuple[float, float]:
        p = self.params
        assert self._backoff_from is not None and self._pending is not None
        travelled = math.hypot(pose[0] - self._backoff_from[0], pose[1] - self._backoff_from[1])
        rear_blocked = False
        if obstacles is not None and len(obstacles):
            ign = self._dock_region(pose) if self._plan_xy is not None else None
            pts = np.asarray(obstacles, dtype=np.float64)[:, :2]
            if ign is not None:
                pts = pts[~ign.contains(pts)]
            # Only what lies behind the robot's centre can come nearer as it backs straight off: the
            # dock in front (outside the ignored box when the robot stands beside it) must not cut
            # the back-off short and leave the re-plan to a frame taken against the dock.
            pts = pts[pts[:, 0] < p.dwa.footprint_offset_x_m]
            probe = np.array([[-d, 0.0, 0.0] for d in (0.03, 0.06, 0.1)])
            rear_blocked = float(footprint_distance(pts, probe, p.dwa).min()) <= p.dwa.clearance_margin_m
        if travelled >= p.backoff_distance_m or rear_blocked or elapsed > p.timeout_backoff_s:
            self.retries += 1
            self.plan_request += 1
            self.controller.reset()
            why = "staging pose reached" if travelled >= p.backoff_distance_m else "back-off cut short"
            detail = f"retry {self.retries} after {self._pending.value} ({why})"
            if p.acquire:
                # The re-plan needs the dock in view again: a back-off from a blocked turn or a
                # detour leaves the camera facing anywhere, and a camera policy's "plan" from a
                # frame without the dock is no plan. Already in view, this costs acquire_look_s.
                self._turned_rad, self._last_yaw = 0.0, None
                self._enter(now, Phase.ACQUIRING, f"{detail}; looking for the dock")
            else:
                self._enter(now, Phase.WAITING_FOR_PLAN, detail)
            self._pending = None
            return 0.0, 0.0
        self._mode = "backing_off"
        dt = p.dwa.control_period_s
        v = max(-p.backoff_speed, vel[0] - p.dwa.acc_lin * dt)
        return v, 0.0

    def status(self, now: float | None = None) -> DockingStatus:
        t = (now if now is not None else (self._last_now or 0.0)) - self._phase_t0
        return DockingStatus(
            phase=self.phase.value,
            failure=self.failure.value if self.failure else None,
            retries=self.retries,
            phase_time_s=float(t),
            plan_request=self.plan_request,
            plan_id=self._plan_id,
            controller_mode=self._mode,
            detail=self.detail,
            nav2_error_code=NAV2_ERROR_CODES[self.failure],
        )

    def stop(self) -> tuple[float, float]:
        """What to publish on shutdown: zero velocity (the node calls this on every exit path)."""
        return 0.0, 0.0
