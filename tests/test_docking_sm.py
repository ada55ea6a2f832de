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
