"""Docking state machine: happy path, timeouts, retries with back-off, cancel, stale inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.control.docking import (
    DockingInputs,
    DockingParams,
    DockingStateMachine,
    Plan,
)
from policies.expert.vpg import plan_vpg

DT = 0.05
NO_PTS = np.zeros((0, 2))


class _Robot:
    """Unicycle that executes commands exactly (odometry = truth)."""

    def __init__(self, pose):
        self.pose = tuple(pose)
        self.vel = (0.0, 0.0)

    def apply(self, cmd):
        self.vel = cmd
        x, y, th = self.pose
        v, w = cmd
        self.pose = (x + v * math.cos(th) * DT, y + v * math.sin(th) * DT, th + w * DT)


def _plan(robot_pose, dock=(0.0, 0.0, 0.0), pid=1):
    xy, yaw = plan_vpg(robot_pose, dock, 0.35)
    return Plan(xy, yaw, tuple(robot_pose), pid)


def _inputs(robot, **kw):
    base = dict(pose=robot.pose, velocity=robot.vel, obstacles_xy=NO_PTS)
    base.update(kw)
    return DockingInputs(**base)


def test_happy_path_phases_and_zero_on_dock() -> None:
    sm = DockingStateMachine()
    r = _Robot((2.0, 0.8, 2.0))
    t = 0.0
    cmd, st = sm.update(t, _inputs(r, start=True))
    assert st.phase == "waiting_for_plan" and cmd == (0.0, 0.0) and st.plan_request == 1
    seen = [st.phase]
    cmd, st = sm.update(t, _inputs(r, plan=_plan(r.pose)))
    for _ in range(2000):
        if st.phase != seen[-1]:
            seen.append(st.phase)
        if st.phase == "docked":
            break
        r.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(r))
    assert seen == ["waiting_for_plan", "approach", "final_alignment", "docked"]
    assert cmd == (0.0, 0.0) and st.failure is None and st.nav2_error_code == 0
    assert math.hypot(r.pose[0] - 0.35, r.pose[1]) < 0.01


def test_no_plan_timeout_fails_with_reason() -> None:
    sm = DockingStateMachine(DockingParams(timeout_waiting_s=2.0))
    r = _Robot((2.0, 0.0, math.pi))
    sm.update(0.0, _inputs(r, start=True))
    _, st = sm.update(1.9, _inputs(r, policy_failure="not_visible"))
    assert st.phase == "waiting_for_plan"
    cmd, st = sm.update(2.1, _inputs(r, policy_failure="not_visible"))
    assert st.phase == "failed" and st.failure == "no_plan" and "not_visible" in st.detail
    assert cmd == (0.0, 0.0) and st.nav2_error_code == 904


def test_approach_timeout_retries_with_backoff_then_fails() -> None:
    p = DockingParams(timeout_approach_s=1.0, max_retries=2, backoff_distance_m=0.1)
    sm = DockingStateMachine(p)
    r = _Robot((3.0, 0.0, math.pi))
    t = 0.0
    sm.update(t, _inputs(r, start=True))
    cmd, st = sm.update(t, _inputs(r, plan=_plan(r.pose)))
    phases = []
    backed = []
    for _ in range(400):
        r.apply(cmd)
        t += DT
        plan = _plan(r.pose, pid=10 + st.plan_request) if st.phase == "waiting_for_plan" else None
        cmd, st = sm.update(t, _inputs(r, plan=plan))
        if not phases or phases[-1] != st.phase:
            phases.append(st.phase)
        if st.phase == "backing_off":
            backed.append(cmd)
        if st.phase == "failed":
            break
    assert st.failure == "timeout" and st.retries == 2 and cmd == (0.0, 0.0)
    assert phases.count("backing_off") == 2
    assert all(v <= 0.0 and w == 0.0 for v, w in backed) and min(v for v, _ in backed) < 0
    assert st.plan_request == 3  # start + two re-plans


def test_cancel_stops_immediately() -> None:
    sm = DockingStateMachine()
    r = _Robot((2.0, 0.0, math.pi))
    sm.update(0.0, _inputs(r, start=True))
    cmd, st = sm.update(0.0, _inputs(r, plan=_plan(r.pose)))
    for k in range(20):
        r.apply(cmd)
        cmd, st = sm.update((k + 1) * DT, _inputs(r))
    assert st.phase == "approach" and cmd != (0.0, 0.0)
    cmd, st = sm.update(1.05, _inputs(r, cancel=True))
    assert cmd == (0.0, 0.0) and st.phase == "failed" and st.failure == "cancelled"
    cmd, st = sm.update(1.1, _inputs(r))
    assert cmd == (0.0, 0.0)


@pytest.mark.parametrize("missing", ["pose", "obstacles_xy"])
def test_stale_inputs_zero_then_fail(missing: str) -> None:
    sm = DockingStateMachine(DockingParams(stale_fail_s=0.5))
    r = _Robot((2.0, 0.0, math.pi))
    sm.update(0.0, _inputs(r, start=True))
    cmd, st = sm.update(0.0, _inputs(r, plan=_plan(r.pose)))
    for k in range(10):
        r.apply(cmd)
        cmd, st = sm.update((k + 1) * DT, _inputs(r))
    assert cmd != (0.0, 0.0)
    cmd, st = sm.update(0.6, _inputs(r, **{missing: None}))
    assert cmd == (0.0, 0.0) and st.phase == "approach"  # stop at once, not yet failed
    cmd, st = sm.update(1.2, _inputs(r, **{missing: None}))
    assert cmd == (0.0, 0.0) and st.phase == "failed" and st.failure == "stale_inputs"


def test_collision_risk_when_blocked_and_lost_dock() -> None:
    p = DockingParams(blocked_fail_s=0.5, lost_dock_s=0.5, max_retries=0)
    r = _Robot((2.0, 0.0, math.pi))
    wall = np.stack([np.full(100, 0.34), np.linspace(-1, 1, 100)], 1)  # right in front of the bumper
    sm = DockingStateMachine(p)
    sm.update(0.0, _inputs(r, start=True))
    sm.update(0.0, _inputs(r, plan=_plan(r.pose)))
    t, st = 0.0, None
    for _ in range(30):
        t += DT
        cmd, st = sm.update(t, _inputs(r, obstacles_xy=wall))
        assert cmd == (0.0, 0.0) or st.phase == "approach"
        if st.phase == "failed":
            break
    assert st.failure == "collision_risk" and st.nav2_error_code == 905
    sm2 = DockingStateMachine(p)
    sm2.update(0.0, _inputs(r, start=True))
    sm2.update(0.0, _inputs(r, plan=_plan(r.pose)))
    for k in range(20):
        cmd, st = sm2.update((k + 1) * DT, _inputs(r, dock_visible=False, policy_failure="too_foreshortened"))
    assert st.failure == "lost_dock" and "too_foreshortened" in st.detail and cmd == (0.0, 0.0)


def test_invalid_plan_rejected() -> None:
    sm = DockingStateMachine()
    r = _Robot((2.0, 0.0, 0.0))
    sm.update(0.0, _inputs(r, start=True))
    bad = Plan(np.zeros((1, 2)), np.zeros(1), r.pose, 3)
    cmd, st = sm.update(0.1, _inputs(r, plan=bad))
    assert st.failure == "invalid_plan" and cmd == (0.0, 0.0)


# ---- acquire phase (perception policies start blind when the dock is out of view) ----------


def _acquire_sm(**kw) -> DockingStateMachine:
    return DockingStateMachine(DockingParams(acquire=True, **kw))


def _run_acquire(sm, robot, visible_when=lambda r, t: None, steps=2000, moves=True):
    """Step the machine from a start request; returns (commands, statuses, final time)."""
    t = 0.0
    cmd, st = sm.update(t, _inputs(robot, start=True))
    cmds, sts = [cmd], [st]
    for _ in range(steps):
        if st.phase != "acquiring":
            break
        if moves:
            robot.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(robot, dock_visible=visible_when(robot, t)))
        cmds.append(cmd)
        sts.append(st)
    return cmds, sts, t


def test_acquire_turns_in_place_until_the_dock_is_in_view_then_waits_for_a_plan() -> None:
    sm = _acquire_sm()
    r = _Robot((2.0, 0.0, 0.0))  # dock at the origin, behind the robot
    # The policy sees the dock once the robot faces within 20 deg of it (yaw pi).
    in_view = lambda rb, _t: abs(math.remainder(rb.pose[2] - math.pi, 2 * math.pi)) < math.radians(20)  # noqa: E731
    cmds, sts, _ = _run_acquire(sm, r, in_view)
    assert sts[0].phase == "acquiring" and cmds[0] == (0.0, 0.0)
    turning = [c for c, s in zip(cmds, sts, strict=True) if s.phase == "acquiring" and c != (0.0, 0.0)]
    assert turning and all(v == 0.0 and 0.0 < w <= sm.params.acquire_rate_rad_s for v, w in turning)
    assert sts[-1].phase == "waiting_for_plan" and cmds[-1] == (0.0, 0.0)
    assert abs(math.remainder(r.pose[2] - math.pi, 2 * math.pi)) < math.radians(25)
    assert math.hypot(r.pose[0] - 2.0, r.pose[1]) < 1e-9  # in place
    # From here the ordinary path: a plan drives the approach.
    cmd, st = sm.update(50.0, _inputs(r, plan=_plan(r.pose)))
    assert st.phase == "approach"


def test_acquire_gives_up_after_one_full_turn_with_dock_not_found() -> None:
    sm = _acquire_sm(acquire_timeout_s=120.0)
    r = _Robot((2.0, 0.0, 0.0))
    cmds, sts, t = _run_acquire(sm, r)
    assert sts[-1].phase == "failed" and sts[-1].failure == "dock_not_found"
    assert cmds[-1] == (0.0, 0.0) and sts[-1].nav2_error_code == 904
    turned = r.pose[2]  # the unicycle integrates yaw without wrapping
    assert 2 * math.pi <= turned < 2 * math.pi + math.radians(5)
    # Bounded by the turn, not the (long) timeout: about 2 pi / rate plus the look and the ramp.
    assert t < 2 * math.pi / sm.params.acquire_rate_rad_s + sm.params.acquire_look_s + 1.0


def test_acquire_times_out_when_the_robot_does_not_turn() -> None:
    sm = _acquire_sm(acquire_timeout_s=5.0)
    r = _Robot((2.0, 0.0, 0.0))
    cmds, sts, t = _run_acquire(sm, r, moves=False)  # wheels spin, the robot stays put
    assert sts[-1].failure == "dock_not_found" and cmds[-1] == (0.0, 0.0)
    assert 5.0 < t <= 5.0 + 2 * DT and "turning 0 deg" in sts[-1].detail


def test_acquire_does_not_move_when_the_dock_is_already_in_view() -> None:
    sm = _acquire_sm()
    r = _Robot((2.0, 0.0, math.pi))
    seen_after = 0.3  # a few camera frames, inside acquire_look_s
    cmds, sts, _ = _run_acquire(sm, r, lambda _r, t: True if t >= seen_after else None)
    assert all(c == (0.0, 0.0) for c in cmds)
    assert sts[-1].phase == "waiting_for_plan" and r.pose == (2.0, 0.0, math.pi)


def test_a_plan_while_acquiring_starts_the_approach() -> None:
    sm = _acquire_sm()
    r = _Robot((2.0, 0.0, math.pi))
    sm.update(0.0, _inputs(r, start=True))
    _, st = sm.update(0.05, _inputs(r, plan=_plan(r.pose)))
    assert st.phase == "approach" and st.plan_id == 1


@pytest.mark.parametrize("how", ["cancel", "stale"])
def test_acquire_exits_with_zero_velocity(how: str) -> None:
    sm = _acquire_sm(stale_fail_s=0.5)
    r = _Robot((2.0, 0.0, 0.0))
    sm.update(0.0, _inputs(r, start=True))
    cmd, st = sm.update(1.5, _inputs(r))
    assert st.phase == "acquiring" and cmd[1] > 0.0  # turning by now
    if how == "cancel":
        cmd, st = sm.update(1.55, _inputs(r, cancel=True))
        assert cmd == (0.0, 0.0) and st.failure == "cancelled"
    else:
        cmd, st = sm.update(1.55, _inputs(r, obstacles_xy=None))  # LiDAR silent: stop at once
        assert cmd == (0.0, 0.0) and st.phase == "acquiring"
        cmd, st = sm.update(2.2, _inputs(r, obstacles_xy=None))
        assert cmd == (0.0, 0.0) and st.failure == "stale_inputs"


def test_acquire_does_not_turn_into_an_obstacle_at_a_corner() -> None:
    sm = _acquire_sm(blocked_fail_s=1.0, max_retries=0)
    r = _Robot((2.0, 0.0, 0.0))
    p = sm.params.dwa
    # A post just outside the front-left corner: turning left sweeps the corner into it.
    corner = np.array(
        [[p.footprint_length_m / 2 + p.footprint_offset_x_m + 0.01, p.footprint_width_m / 2 + 0.02]]
    )
    t, cmd, st = 0.0, *sm.update(0.0, _inputs(r, start=True, obstacles_xy=corner))
    cmds = [cmd]
    while st.phase == "acquiring" and t < 5.0:
        t += DT
        cmd, st = sm.update(t, _inputs(r, obstacles_xy=corner))
        cmds.append(cmd)
    assert all(c == (0.0, 0.0) for c in cmds)
    assert st.phase == "failed" and st.failure == "collision_risk"


def _dock_with_contact(sm, robot, plan, contact_x, steps=3000):
    """Drive ``plan``; the charger reports contact once the robot is at ``x <= contact_x``."""
    t = 0.0
    sm.update(t, _inputs(robot, start=True))
    cmd, st = sm.update(t, _inputs(robot, plan=plan, contact=False))
    modes = set()
    for _ in range(steps):
        if st.phase in ("docked", "failed"):
            break
        robot.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(robot, contact=robot.pose[0] <= contact_x))
        modes.add(st.controller_mode)
    return cmd, st, modes


def test_a_plan_ending_short_of_the_dock_creeps_on_to_contact() -> None:
    # The true docked pose is x = 0.35; the plan's dock estimate is 15 cm long, so it ends at 0.50.
    r = _Robot((2.0, 0.3, math.pi))
    cmd, st, modes = _dock_with_contact(
        DockingStateMachine(), r, _plan(r.pose, dock=(0.15, 0.0, 0.0)), contact_x=0.35
    )
    assert st.phase == "docked" and st.failure is None and cmd == (0.0, 0.0)
    assert "seeking_contact" in modes
    assert 0.33 < r.pose[0] <= 0.35 and abs(r.pose[1]) < 0.01


def test_without_the_creep_the_same_plan_stops_short_and_fails_no_contact() -> None:
    r = _Robot((2.0, 0.3, math.pi))
    sm = DockingStateMachine(DockingParams(contact_seek_m=0.0, max_retries=0))
    cmd, st, modes = _dock_with_contact(sm, r, _plan(r.pose, dock=(0.15, 0.0, 0.0)), contact_x=0.35)
    assert st.phase == "failed" and st.failure == "no_contact" and cmd == (0.0, 0.0)
    assert "seeking_contact" not in modes and abs(r.pose[0] - 0.50) < 0.01


def test_the_creep_is_bounded_then_no_contact_with_zero_velocity() -> None:
    r = _Robot((2.0, 0.3, math.pi))
    sm = DockingStateMachine(DockingParams(contact_seek_m=0.2, max_retries=0))
    cmd, st, _ = _dock_with_contact(sm, r, _plan(r.pose, dock=(0.15, 0.0, 0.0)), contact_x=-1.0)
    assert st.phase == "failed" and st.failure == "no_contact" and cmd == (0.0, 0.0)
    assert "creeping 0.2" in st.detail
    assert 0.50 - 0.2 - 0.01 < r.pose[0] < 0.50 - 0.2 + 0.005  # stopped within the budget


def test_the_creep_stops_for_an_obstacle_beside_the_robot() -> None:
    r = _Robot((2.0, 0.3, math.pi))
    sm = DockingStateMachine(DockingParams(max_retries=0))
    plan = _plan(r.pose, dock=(0.15, 0.0, 0.0))
    t = 0.0
    sm.update(t, _inputs(r, start=True))
    cmd, st = sm.update(t, _inputs(r, plan=plan, contact=False))
    while st.controller_mode != "seeking_contact" and st.phase not in ("docked", "failed"):
        r.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(r, contact=False))
    assert st.controller_mode == "seeking_contact"
    # A chair leg appears 1 cm from the robot's flank (base_link), away from the dock.
    half_width = sm.params.dwa.footprint_width_m / 2
    leg = np.array([[0.0, half_width + 0.01]])
    x_stop = r.pose[0]
    for _ in range(200):
        r.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(r, contact=False, obstacles_xy=leg))
        if st.phase == "failed":
            break
    assert st.failure == "no_contact" and cmd == (0.0, 0.0)
    assert abs(r.pose[0] - x_stop) < 0.01  # braked at once instead of creeping on


def test_no_creep_without_any_charger_signal() -> None:
    # The robot's launch requires contact; with no battery_state at all (contact None) the robot
    # must not push on into the dock looking for a signal that cannot come.
    r = _Robot((2.0, 0.3, math.pi))
    sm = DockingStateMachine(DockingParams(require_contact=True, max_retries=0))
    plan = _plan(r.pose, dock=(0.15, 0.0, 0.0))
    t = 0.0
    sm.update(t, _inputs(r, start=True))
    cmd, st = sm.update(t, _inputs(r, plan=plan))
    modes = set()
    for _ in range(3000):
        if st.phase in ("docked", "failed"):
            break
        r.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(r))
        modes.add(st.controller_mode)
    assert st.failure == "no_contact" and "seeking_contact" not in modes
    assert abs(r.pose[0] - 0.50) < 0.01


BAND_RAD = math.atan(0.005 / 0.12)  # the plates' spring travel over their spacing: +-2.4 deg


class _PlatesRobot(_Robot):
    """The unicycle against the dock's plates (at x = 0.35, robot facing -x): it cannot advance
    past them, and the charger conducts only while it is pressed there within the band."""

    def apply(self, cmd):
        super().apply(cmd)
        x, y, th = self.pose
        self.pose = (max(x, 0.35), y, th)

    def contact(self) -> bool:
        return self.pose[0] <= 0.3501 and abs(math.remainder(self.pose[2] - math.pi, math.tau)) <= BAND_RAD


def _dock_on_plates(sm, robot, plan, steps=3000):
    t = 0.0
    sm.update(t, _inputs(robot, start=True))
    cmd, st = sm.update(t, _inputs(robot, plan=plan, contact=False))
    modes, yaws = [], []
    for _ in range(steps):
        if st.phase in ("docked", "failed"):
            break
        robot.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(robot, contact=robot.contact()))
        modes.append(st.controller_mode)
        yaws.append(math.remainder(robot.pose[2] - math.pi, math.tau))
    return cmd, st, modes, yaws


def _heading_off_plan(err_deg: float):
    """A plan to the dock whose final heading is ``err_deg`` off the true dock axis."""
    r = _PlatesRobot((2.0, 0.0, math.pi))
    xy, yaw = plan_vpg(r.pose, (0.0, 0.0, math.radians(err_deg)), 0.35)
    return r, Plan(xy, yaw, tuple(r.pose), 1)


@pytest.mark.parametrize("err_deg", [2.2, -2.2, 1.0])
def test_seating_settles_in_the_middle_of_the_charging_band(err_deg: float) -> None:
    r, plan = _heading_off_plan(err_deg)
    cmd, st, modes, yaws = _dock_on_plates(
        DockingStateMachine(DockingParams(seat=True, max_retries=0)), r, plan
    )
    assert st.phase == "docked" and cmd == (0.0, 0.0) and "seated" in st.detail
    assert "seating" in modes
    assert abs(yaws[-1]) < math.radians(0.6)  # square to the dock, far from either edge
    assert max(abs(y) for y in yaws) < BAND_RAD + math.radians(8.0)  # bounded sweep


def test_without_seating_contact_is_made_and_kept_at_the_band_edge() -> None:
    r, plan = _heading_off_plan(2.2)
    cmd, st, modes, yaws = _dock_on_plates(DockingStateMachine(DockingParams(max_retries=0)), r, plan)
    assert st.phase == "docked" and "seating" not in modes
    assert abs(yaws[-1]) > math.radians(1.8)  # what the springs push back out of


def test_seating_that_loses_the_charger_fails_no_contact_with_zero_velocity() -> None:
    r, plan = _heading_off_plan(1.0)
    sm = DockingStateMachine(DockingParams(seat=True, max_retries=0))
    t = 0.0
    sm.update(t, _inputs(r, start=True))
    cmd, st = sm.update(t, _inputs(r, plan=plan, contact=False))
    seating_since = None
    for _ in range(3000):
        if st.phase in ("docked", "failed"):
            break
        r.apply(cmd)
        t += DT
        # the charger conducts once, then never again (a broken contact, a dead dock)
        contact = r.contact() and seating_since is None
        cmd, st = sm.update(t, _inputs(r, contact=contact))
        if st.controller_mode == "seating" and seating_since is None:
            seating_since = t
    assert seating_since is not None
    assert st.phase == "failed" and st.failure == "no_contact" and cmd == (0.0, 0.0)
    assert "while seating" in st.detail
    assert t - seating_since < sm.params.seat_timeout_s  # the sweeps' bounds end it, not the timeout


class _ChatteringPlates(_PlatesRobot):
    """Near the band's edges the springs chatter: the charger drops out on random samples."""

    def __init__(self, pose, seed: int = 0):
        super().__init__(pose)
        self.rng = np.random.default_rng(seed)

    def contact(self) -> bool:
        err = abs(math.remainder(self.pose[2] - math.pi, math.tau))
        if super().contact() and err > BAND_RAD - math.radians(0.5):
            return bool(self.rng.random() < 0.6)
        return super().contact()


@pytest.mark.parametrize("debounce_s, settles", [(0.15, True), (0.0, False)])
def test_seating_sees_through_a_chattering_charger_at_the_band_edge(debounce_s: float, settles: bool) -> None:
    results = []
    for seed in range(4):
        r = _ChatteringPlates((2.0, 0.0, math.pi), seed)
        xy, yaw = plan_vpg(r.pose, (0.0, 0.0, math.radians(2.2)), 0.35)
        sm = DockingStateMachine(DockingParams(seat=True, max_retries=0, seat_debounce_s=debounce_s))
        _, st, _, yaws = _dock_on_plates(sm, r, Plan(xy, yaw, tuple(r.pose), 1))
        results.append(st.phase == "docked" and abs(yaws[-1]) < math.radians(0.6))
    assert all(results) if settles else not all(results)


def _world_points_in_base(pose, pts_world: np.ndarray) -> np.ndarray:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    d = pts_world - np.array([x, y])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def _wall_at_x(x: float, half_span: float) -> np.ndarray:
    ys = np.arange(-half_span, half_span + 1e-9, 0.02)
    return np.stack([np.full_like(ys, x), ys], axis=1)


def _drive_with_obstacles(sm, robot, plan, obstacles_world, contact_x, seconds):
    """Like ``_dock_with_contact``, with world-fixed obstacle points seen from the robot
    (``obstacles_world``: (N, 2), or a function of the phase giving them)."""
    where = obstacles_world if callable(obstacles_world) else (lambda phase: obstacles_world)
    t = 0.0
    sm.update(t, _inputs(robot, start=True))
    pts = _world_points_in_base(robot.pose, where("idle"))
    cmd, st = sm.update(t, _inputs(robot, plan=plan, contact=False, obstacles_xy=pts))
    details = [st.detail]
    while t < seconds and st.phase not in ("docked", "failed"):
        robot.apply(cmd)
        t += DT
        pts = _world_points_in_base(robot.pose, where(st.phase))
        cmd, st = sm.update(t, _inputs(robot, contact=robot.pose[0] <= contact_x, obstacles_xy=pts))
        if st.detail != details[-1]:
            details.append(st.detail)
    return t, cmd, st, details


@pytest.mark.parametrize("deep_m, side_m", [(0.0, 0.0), (0.15, 0.0), (0.10, 0.07), (0.0, -0.07)])
def test_the_perception_dock_box_covers_the_dock_face_of_a_plan_ending_too_deep_or_aside(
    deep_m: float, side_m: float
) -> None:
    # The dock face is at x = 0.044 (the robot's front at the docked pose x = 0.35, facing -x),
    # 0.6 m wide. A perceived dock ``deep_m`` too deep and ``side_m`` aside moves the plan's end,
    # and the ignored box with it: the face the robot must touch has to stay inside the box, or
    # the robot stops for it short of the charger. The tight default box (exact plans) does not
    # allow for a 15 cm deep one.
    from cosim.run.graph import PERCEPTION_DOCKING

    box = {k: v for k, v in PERCEPTION_DOCKING.items() if k.startswith("dock_region")}
    robot = (0.7, 0.0, math.pi)
    face = _world_points_in_base(robot, _wall_at_x(0.05, 0.30))
    plan = _plan((2.0, side_m, math.pi), dock=(-deep_m, side_m, 0.0))
    for params, covers in ((DockingParams(**box), True), (DockingParams(), deep_m < 0.1 and side_m == 0)):
        sm = DockingStateMachine(params)
        assert sm._accept_plan(plan) is None
        assert bool(sm._dock_region(robot).contains(face).all()) is covers


class _StuckRobot(_Robot):
    """Wheels turn as commanded (the twist says so), the base does not move: pushed against
    something the LiDAR does not see, or wheels spinning on a slippery floor."""

    def apply(self, cmd):
        self.vel = cmd


@pytest.mark.parametrize("stall_s", [3.0, 6.0])
def test_a_robot_that_stops_moving_along_the_plan_fails_as_timeout_after_stall_s(stall_s: float) -> None:
    r = _StuckRobot((2.0, 0.3, math.pi))
    sm = DockingStateMachine(DockingParams(stall_s=stall_s, max_retries=0))
    t, cmd, st, _ = _drive_with_obstacles(sm, r, _plan(r.pose), np.zeros((0, 2)), -1.0, 60.0)
    assert st.phase == "failed" and st.failure == "timeout" and cmd == (0.0, 0.0)
    assert "no progress" in st.detail
    assert stall_s < t <= stall_s + 2 * DT


def test_without_the_stall_watchdog_a_stuck_robot_waits_for_the_phase_limit() -> None:
    r = _StuckRobot((2.0, 0.3, math.pi))
    sm = DockingStateMachine(DockingParams(stall_s=0.0, timeout_approach_s=20.0, max_retries=0))
    t, cmd, st, _ = _drive_with_obstacles(sm, r, _plan(r.pose), np.zeros((0, 2)), -1.0, 60.0)
    assert st.failure == "timeout" and "exceeded 20 s" in st.detail and t > 20.0


class _WalledRobot(_Robot):
    """Stops against the dock face: never farther than x = 0.349 (front 1 mm into the face)."""

    def apply(self, cmd):
        super().apply(cmd)
        self.pose = (max(self.pose[0], 0.349), *self.pose[1:])


@pytest.mark.parametrize("behind", [False, True])
def test_the_back_off_is_cut_short_only_by_what_lies_behind_the_robot(behind: bool) -> None:
    # Pressed against the dock face (x = 0.044) by a plan 15 cm too deep, whose tight dock box
    # begins beyond the face: no progress, timeout, back off 0.4 m. The face the robot backs away
    # from must not cut the back-off short (the re-plan would come from a frame against the
    # dock); something 5 cm behind its rear (at x = 0.654) when it starts must.
    r = _WalledRobot((0.349, 0.0, math.pi))
    sm = DockingStateMachine(DockingParams(max_retries=1, stall_s=2.0))
    face = _wall_at_x(0.045, 1.0)
    rear = _wall_at_x(0.705, 0.5)

    def obstacles(phase: str) -> np.ndarray:
        return np.concatenate([face, rear]) if behind and phase == "backing_off" else face

    ahead = np.linspace(0.0, 0.149, 16)  # straight on to x = 0.20, the end of the deep plan
    plan = Plan(np.stack([ahead, np.zeros_like(ahead)], axis=1), np.zeros_like(ahead), r.pose, 1)
    _, _, st, details = _drive_with_obstacles(sm, r, plan, obstacles, -1.0, 60.0)
    retry = next(d for d in details if d.startswith("retry 1"))
    assert any(d.startswith("timeout: no progress") for d in details)
    assert ("cut short" in retry) is behind and ("staging pose reached" in retry) is not behind


@pytest.mark.parametrize("acquire", [True, False])
def test_after_a_back_off_a_perception_policy_looks_for_the_dock_again_before_the_re_plan(
    acquire: bool,
) -> None:
    # The approach times out facing away from the dock (a detour); after backing off, a camera
    # policy must see the dock again before it plans: the robot turns until the policy reports it.
    r = _Robot((2.0, 0.0, 0.0))  # dock at the origin, behind the robot
    sm = DockingStateMachine(
        DockingParams(acquire=acquire, timeout_approach_s=1.0, backoff_distance_m=0.1, max_retries=1)
    )
    facing_dock = lambda: abs(math.remainder(r.pose[2] - math.pi, 2 * math.pi)) < math.radians(20)  # noqa: E731
    away = Plan(np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros(2), r.pose, 1)  # drives away from it
    t = 0.0
    cmd, st = sm.update(t, _inputs(r, start=True, dock_visible=False))
    phases = [st.phase]
    for _ in range(2000):  # 100 s at most
        r.apply(cmd)
        t += DT
        plan = away if st.plan_request == 1 and st.plan_id is None else None
        cmd, st = sm.update(t, _inputs(r, plan=plan, dock_visible=facing_dock()))
        if st.phase != phases[-1]:
            phases.append(st.phase)
        if st.retries == 1 and st.phase == "waiting_for_plan" or st.phase == "failed":
            break
    assert st.phase == "waiting_for_plan" and "backing_off" in phases
    after = phases[phases.index("backing_off") + 1 :]
    assert after == (["acquiring", "waiting_for_plan"] if acquire else ["waiting_for_plan"])
    assert facing_dock() is acquire and cmd == (0.0, 0.0)


def _dock_then(sm: DockingStateMachine, r: _Robot) -> float:
    """Dock ``r`` from 2 m (the happy path); the time of the docked status."""
    t = 0.0
    sm.update(t, _inputs(r, start=True))
    cmd, st = sm.update(t, _inputs(r, plan=_plan(r.pose)))
    while st.phase != "docked":
        r.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(r))
        assert t < 200
    return t


def test_undock_backs_straight_out_and_stops() -> None:
    sm = DockingStateMachine(DockingParams(undock_distance_m=0.5))
    r = _Robot((2.0, 0.8, 2.0))
    t = _dock_then(sm, r)
    docked = r.pose
    cmd, st = sm.update(t, _inputs(r, undock=True))
    assert st.phase == "undocking" and st.failure is None
    speeds = []
    while st.phase == "undocking":
        speeds.append(cmd)
        r.apply(cmd)
        t += DT
        cmd, st = sm.update(t, _inputs(r))
        assert t < 400
    assert st.phase == "undocked" and cmd == (0.0, 0.0)
    assert all(v <= 0.0 and w == 0.0 for v, w in speeds) and min(v for v, _ in speeds) >= -0.1 - 1e-9
    out = math.hypot(r.pose[0] - docked[0], r.pose[1] - docked[1])
    assert 0.499 <= out <= 0.5 + 0.1 * DT + 1e-9
    assert abs(r.pose[2] - docked[2]) < 1e-9  # straight back, heading kept
    # and docking again from there is an ordinary start
    cmd, st = sm.update(t, _inputs(r, start=True))
    assert st.phase == "waiting_for_plan"


def test_undocking_is_cancelled_or_times_out_with_zero() -> None:
    sm = DockingStateMachine(DockingParams(timeout_undock_s=2.0))
    r = _Robot((0.35, 0.0, math.pi))
    _, st = sm.update(0.0, _inputs(r, undock=True))
    assert st.phase == "undocking"
    cmd, st = sm.update(0.1, _inputs(r, cancel=True))
    assert (st.phase, st.failure, cmd) == ("failed", "cancelled", (0.0, 0.0))
    sm.update(1.0, _inputs(r, undock=True))
    stuck = _Robot(r.pose)  # pinned: the wheels turn, the pose does not change
    cmd, st = sm.update(2.9, _inputs(stuck))
    assert st.phase == "undocking" and cmd[0] < 0
    cmd, st = sm.update(3.1, _inputs(stuck))
    assert (st.phase, st.failure, cmd) == ("failed", "timeout", (0.0, 0.0))
    assert st.retries == 0 and st.nav2_error_code == 905  # not retried: no plan to retry
    # an undock request while docking runs is ignored
    sm.update(4.0, _inputs(r, start=True))
    _, st = sm.update(4.1, _inputs(r, undock=True))
    assert st.phase == "waiting_for_plan"
