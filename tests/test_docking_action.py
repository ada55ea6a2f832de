"""Nav2's DockRobot action over Zenoh: goals, feedback, results with 901-906 codes, cancel, silence.

The server (:class:`policies.control.docking_action.DockingActionServer`) and the client
(``cosim robot dock``, :func:`runtime.robot.dock`) talk through a real Zenoh router; a scripted
docking stack answers ``dock/start`` with the controller's ``dock/status`` sequence.
"""

from __future__ import annotations

import threading
import time

import pytest

from bridge import dock_action as da
from bridge import messages as msgs
from bridge.transport import zenoh_config

pytestmark = pytest.mark.process


class ScriptedStack:
    """Answers each ``dock/start`` with ``script`` [(phase, retries, result_code)] every 0.1 s;
    ``then_silent``: stops answering after the script; a ``cancel`` ends the request as cancelled."""

    def __init__(self, endpoint: str, script, then_silent: bool = False, hold_last: bool = False):
        import zenoh

        self.session = zenoh.open(zenoh_config(mode="client", connect=[endpoint]))
        self.pub = self.session.declare_publisher("scout/dock/status")
        self.script, self.then_silent, self.hold_last = script, then_silent, hold_last
        self.commands: list[tuple[str, int]] = []
        self.cancelled = threading.Event()
        self.sub = self.session.declare_subscriber("scout/dock/start", self._on_command)
        self.threads: list[threading.Thread] = []

    def _status(self, rid: int, phase: str, retries: int, code: str = "") -> None:
        st = msgs.make(
            msgs.DOCK_STATUS,
            header=time.time(),
            request_id=rid,
            phase=phase,
            result_code=code,
            message=phase,
            retries=retries,
            plan_request=0,
        )
        self.pub.put(msgs.serialize(st, msgs.DOCK_STATUS))

    def _on_command(self, sample) -> None:
        cmd = msgs.decode(sample.payload.to_bytes(), msgs.DOCK_COMMAND)
        self.commands.append((cmd.command, int(cmd.request_id)))
        if cmd.command == "cancel":
            self.cancelled.set()
            if not self.then_silent:  # a dead controller answers nothing
                self._status(int(cmd.request_id), "failed", 0, "cancelled")
        else:
            t = threading.Thread(target=self._run, args=(int(cmd.request_id),), daemon=True)
            self.threads.append(t)
            t.start()

    def _run(self, rid: int) -> None:
        for phase, retries, code in self.script:
            if self.cancelled.is_set():
                return
            self._status(rid, phase, retries, code)
            time.sleep(0.1)
        while self.hold_last and not self.cancelled.is_set():
            phase, retries, code = self.script[-1]
            self._status(rid, phase, retries, code)
            time.sleep(0.1)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def server(zenoh_router):
    import zenoh

    from policies.control.docking_action import DockingActionServer

    endpoint, _ = zenoh_router
    session = zenoh.open(zenoh_config(mode="client", connect=[endpoint]))
    srv = DockingActionServer(session, "scout", silence_s=0.5, answer_s=2.0)
    yield endpoint, srv
    srv.close()
    session.close()


def _dock(endpoint: str, capsys, timeout_s: float = 10.0) -> tuple[str, int, str]:
    from runtime.robot import dock

    result, status = dock([endpoint], timeout_s=timeout_s)
    return result, status, capsys.readouterr().out


def test_a_goal_docks_with_feedback_and_its_retries(server, capsys):
    endpoint, srv = server
    script = [
        ("waiting_for_plan", 0, ""),
        ("approach", 0, ""),
        ("backing_off", 1, ""),
        ("approach", 1, ""),
        ("final_alignment", 1, ""),
        ("docked", 1, "success"),
    ]
    stack = ScriptedStack(endpoint, script)
    try:
        result, status, out = _dock(endpoint, capsys)
    finally:
        stack.close()
    assert (result, status) == ("docked", 0), out
    assert "Nav2 error 0 NONE, retries 1" in out
    for name in ("INITIAL_PERCEPTION", "CONTROLLING", "RETRY"):
        assert f"feedback {name}" in out, out
    assert srv.goal is not None and srv.goal.status == da.STATUS_SUCCEEDED
    assert [c for c, _ in stack.commands] == ["start"]
    assert stack.commands[0][1] == srv.goal.request_id == da.request_id_of(srv.goal.goal_id)


@pytest.mark.parametrize(
    "code, nav2, name",
    [
        ("no_contact", 906, "FAILED_TO_CHARGE"),
        ("lost_dock", 904, "FAILED_TO_DETECT_DOCK"),
        ("timeout", 905, "FAILED_TO_CONTROL"),
    ],
)
def test_a_failure_gives_its_nav2_error_code(server, capsys, code, nav2, name):
    endpoint, srv = server
    stack = ScriptedStack(endpoint, [("approach", 0, ""), ("failed", 2, code)])
    try:
        result, status, out = _dock(endpoint, capsys)
    finally:
        stack.close()
    assert (result, status) == (f"failed:{code}", 1), out
    assert f"Nav2 error {nav2} {name}, retries 2" in out
    assert srv.goal.status == da.STATUS_ABORTED and srv.goal.error_code == nav2


def test_giving_up_cancels_the_goal_and_the_stack_stops(server, capsys):
    endpoint, srv = server
    stack = ScriptedStack(endpoint, [("approach", 0, "")], hold_last=True)
    try:
        result, status, out = _dock(endpoint, capsys, timeout_s=1.5)
        assert stack.cancelled.wait(5.0)
        deadline = time.monotonic() + 5.0
        while srv.goal.status != da.STATUS_CANCELED and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stack.close()
    assert (result, status) == ("failed:timeout", 1), out
    assert [c for c, _ in stack.commands] == ["start", "cancel"]
    assert srv.goal.status == da.STATUS_CANCELED


def test_a_silent_controller_aborts_the_goal(server, capsys):
    endpoint, srv = server
    stack = ScriptedStack(endpoint, [("approach", 0, "")], then_silent=True)
    try:
        t0 = time.monotonic()
        result, status, out = _dock(endpoint, capsys)
        took = time.monotonic() - t0
    finally:
        stack.close()
    assert (result, status) == ("failed:controller_lost", 1), out
    assert "Nav2 error 999 UNKNOWN" in out and took < 5.0
    assert ("cancel", srv.goal.request_id) in stack.commands  # the stack is told to stop too


def test_a_second_goal_while_one_runs_is_rejected(server, capsys):
    endpoint, srv = server
    stack = ScriptedStack(endpoint, [("approach", 0, "")], hold_last=True)
    first: dict = {}
    runner = threading.Thread(target=lambda: first.update(r=_dock(endpoint, capsys, timeout_s=3.0)))
    try:
        runner.start()
        deadline = time.monotonic() + 5.0
        while (srv.goal is None or srv.goal.status != da.STATUS_EXECUTING) and time.monotonic() < deadline:
            time.sleep(0.05)
        from runtime.robot import dock

        assert dock([endpoint], timeout_s=2.0) == ("failed:rejected", 1)
        runner.join(10.0)
    finally:
        stack.close()
    assert first["r"][0] == "failed:timeout"


def test_no_server_is_named(zenoh_router, capsys):
    endpoint, _ = zenoh_router
    result, status, out = _dock(endpoint, capsys, timeout_s=2.0)
    assert (result, status) == ("failed:controller_lost", 1)
    assert "no DockRobot server answered" in out


def test_an_undock_goal_backs_out_through_undock_robot(server, capsys):
    """UndockRobot: the stack gets an ``undock`` request and its ``undocked`` phase ends the goal."""
    from runtime.robot import undock

    endpoint, srv = server
    stack = ScriptedStack(endpoint, [("undocking", 0, ""), ("undocking", 0, ""), ("undocked", 0, "")])
    try:
        result, status = undock([endpoint], timeout_s=10.0)
    finally:
        stack.close()
    out = capsys.readouterr().out
    assert (result, status) == ("undocked", 0), out
    assert [c for c, _ in stack.commands] == ["undock"]
    assert srv.goal.action.name == "undock_robot" and srv.goal.status == da.STATUS_SUCCEEDED
    stack = ScriptedStack(endpoint, [("undocking", 0, ""), ("failed", 0, "timeout")])
    try:
        assert undock([endpoint], timeout_s=10.0) == ("failed:FAILED_TO_CONTROL", 1)
    finally:
        stack.close()
