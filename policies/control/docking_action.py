"""Nav2's docking interface over Zenoh: a ``DockRobot`` action server in front of the docking stack.

A mission executive or a Nav2 behaviour tree docks a robot by sending ``nav2_msgs/action/DockRobot``
goals; this server takes them and drives the project's own docking request (``dock/start``,
``cosim_msgs/DockCommand``) and status (``dock/status``, ``cosim_msgs/DockStatus``, the
controller's typed phases and failures). The action's parts sit on the keys zenoh-bridge-ros2dds
gives the ROS 2 action ``/<namespace>/dock_robot``, CDR-encoded as ROS 2 sends them:

============================================  ===========  =====================================
key                                           kind         payload
============================================  ===========  =====================================
``<ns>/dock_robot/_action/send_goal``         queryable    DockRobot_SendGoal_Request / _Response
``<ns>/dock_robot/_action/get_result``        queryable    DockRobot_GetResult_Request / _Response
``<ns>/dock_robot/_action/cancel_goal``       queryable    action_msgs CancelGoal_Request / _Response
``<ns>/dock_robot/_action/feedback``          publisher    DockRobot_FeedbackMessage
``<ns>/dock_robot/_action/status``            publisher    action_msgs/GoalStatusArray
============================================  ===========  =====================================

One goal at a time: a goal sent while another runs is rejected (``accepted: false``). The
stack's request id is the goal id's first four bytes (never 0), so a client that also listens
to ``dock/status`` can follow its goal there. Feedback ``state``: INITIAL_PERCEPTION (2) while
the controller acquires the dock and waits for a plan, CONTROLLING (3) while it approaches and
aligns, RETRY (5) while it backs off for another attempt, with ``num_retries``. The result:
``success`` and ``error_code`` from :data:`policies.control.docking.NAV2_ERROR_CODES` (901-906,
999), the goal status SUCCEEDED (4), CANCELED (5) or ABORTED (6). A controller that falls silent
for ``silence_s`` aborts the goal with 999, and the server asks the stack to cancel.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from bridge import messages as msgs
from bridge.dock_action import (
    STATUS_ABORTED,
    STATUS_ACCEPTED,
    STATUS_CANCELED,
    STATUS_CANCELING,
    STATUS_EXECUTING,
    STATUS_SUCCEEDED,
    TERMINAL,
    UNKNOWN_ERROR,
    action_key,
    request_id_of,
)
from bridge.dock_action import time_msg as _time
from bridge.dock_action import uuid_msg as _uuid
from bridge.transport import resolve_key
from policies.control.docking import NAV2_ERROR_CODES, Failure

log = logging.getLogger(__name__)


def nav2_error_code(result_code: str) -> int:
    """Nav2's error code for the controller's typed failure (``dock/status`` ``result_code``)."""
    try:
        return NAV2_ERROR_CODES[Failure(result_code)]
    except ValueError:
        return UNKNOWN_ERROR


PHASE_STATE = {  # the controller's phase -> the DockRobot feedback state
    "acquiring": 2,  # INITIAL_PERCEPTION
    "waiting_for_plan": 2,
    "approach": 3,  # CONTROLLING
    "final_alignment": 3,
    "backing_off": 5,  # RETRY
}


@dataclass(frozen=True)
class ActionSpec:
    """One of the two actions the server serves: its name, the stack command it sends, its types."""

    name: str
    command: str
    send_goal: tuple[str, str]  # request, response types
    get_result: tuple[str, str]
    result: str
    success_phase: str
    feedback: bool


DOCK = ActionSpec(
    "dock_robot",
    "start",
    (msgs.DOCK_ROBOT_SEND_GOAL_REQUEST, msgs.DOCK_ROBOT_SEND_GOAL_RESPONSE),
    (msgs.DOCK_ROBOT_GET_RESULT_REQUEST, msgs.DOCK_ROBOT_GET_RESULT_RESPONSE),
    "nav2_msgs/action/DockRobot_Result",
    "docked",
    True,
)
UNDOCK = ActionSpec(
    "undock_robot",
    "undock",
    (msgs.UNDOCK_ROBOT_SEND_GOAL_REQUEST, msgs.UNDOCK_ROBOT_SEND_GOAL_RESPONSE),
    (msgs.UNDOCK_ROBOT_GET_RESULT_REQUEST, msgs.UNDOCK_ROBOT_GET_RESULT_RESPONSE),
    "nav2_msgs/action/UndockRobot_Result",
    "undocked",
    False,  # UndockRobot's feedback is empty: none is sent
)


@dataclass
class Goal:
    goal_id: bytes
    request_id: int
    accepted_t: float
    action: ActionSpec = DOCK
    status: int = STATUS_ACCEPTED
    error_code: int = 0
    retries: int = 0
    phase: str = ""
    heard: float | None = None
    waiting: list[Any] = field(default_factory=list)  # get_result queries to answer at the end


class DockingActionServer:
    """Serves ``DockRobot`` on ``session`` for the docking stack of ``namespace`` (module docstring).

    ``silence_s``: ``dock/status`` silent this long while a goal runs aborts it (999);
    ``answer_s``: no status at all this long after the goal was accepted aborts it too.
    """

    def __init__(
        self,
        session: Any,
        namespace: str = "scout",
        prefix: str = "",
        silence_s: float = 0.5,
        answer_s: float = 5.0,
    ) -> None:
        self.session, self.namespace, self.prefix = session, namespace, prefix
        self.silence_s, self.answer_s = float(silence_s), float(answer_s)
        self.lock = threading.Lock()
        self.goal: Goal | None = None
        self._start = session.declare_publisher(resolve_key("dock/start", namespace, prefix))
        self._entities: list[Any] = [
            session.declare_subscriber(resolve_key("dock/status", namespace, prefix), self._on_status)
        ]
        self._publishers: dict[tuple[str, str], Any] = {}
        for spec in (DOCK, UNDOCK):

            def key(part: str, spec: ActionSpec = spec) -> str:
                return action_key(part, namespace, prefix, spec.name)

            for part in ("feedback", "status"):
                self._publishers[(spec.name, part)] = session.declare_publisher(key(part))
            for part, handler in (
                ("send_goal", self._on_send_goal),
                ("get_result", self._on_get_result),
                ("cancel_goal", self._on_cancel),
            ):
                self._entities.append(
                    session.declare_queryable(key(part), lambda q, h=handler, spec=spec: h(q, spec))
                )
        self._stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="dock-robot-watchdog", daemon=True)
        self._watchdog.start()

    # --- the action's services ---

    def _on_send_goal(self, query: Any, spec: ActionSpec) -> None:
        request_type, response_type = spec.send_goal
        try:
            req = msgs.deserialize(query.payload.to_bytes(), request_type)
        except (msgs.MessageError, AttributeError):
            log.warning("%s send_goal: undecodable request ignored", spec.name)
            return
        goal_id = bytes(req.goal_id.uuid)
        now = time.time()
        with self.lock:
            # One goal at a time, docking or undocking: the robot does one or the other.
            busy = self.goal is not None and self.goal.status not in TERMINAL
            if not busy:
                self.goal = Goal(goal_id, request_id_of(goal_id), time.monotonic(), action=spec)
                rid = self.goal.request_id
        reply = msgs.make(response_type, accepted=not busy, stamp=_time(now))
        query.reply(query.key_expr, msgs.serialize(reply, response_type))
        if busy:
            log.warning("%s goal rejected: another goal is running", spec.name)
            return
        self._command(spec.command, rid)
        log.info("%s goal accepted: request %d", spec.name, rid)
        self._publish_status()

    def _on_get_result(self, query: Any, spec: ActionSpec) -> None:
        try:
            req = msgs.deserialize(query.payload.to_bytes(), spec.get_result[0])
        except (msgs.MessageError, AttributeError):
            return
        goal_id = bytes(req.goal_id.uuid)
        with self.lock:
            goal = self.goal
            if goal is None or goal.goal_id != goal_id or goal.action != spec:
                goal = None
            if goal is not None and goal.status not in TERMINAL:
                goal.waiting.append(query)  # answered when the goal ends
                return
        self._reply_result(query, goal, spec)

    def _on_cancel(self, query: Any, spec: ActionSpec) -> None:
        try:
            req = msgs.deserialize(query.payload.to_bytes(), msgs.CANCEL_GOAL_REQUEST)
        except (msgs.MessageError, AttributeError):
            return
        goal_id = bytes(req.goal_info.goal_id.uuid)
        with self.lock:
            goal = self.goal
            match = goal is not None and goal.action == spec and (goal_id == goal.goal_id or not any(goal_id))
            code = 2 if not match else (3 if goal.status in TERMINAL else 0)  # type: ignore[union-attr]
            if code == 0:
                goal.status = STATUS_CANCELING  # type: ignore[union-attr]
        canceling = [req.goal_info] if code == 0 else []
        reply = msgs.make(msgs.CANCEL_GOAL_RESPONSE, return_code=code, goals_canceling=canceling)
        query.reply(query.key_expr, msgs.serialize(reply, msgs.CANCEL_GOAL_RESPONSE))
        if code == 0:
            self._command("cancel", goal.request_id)  # type: ignore[union-attr]
            self._publish_status()

    # --- the stack's status ---

    def _on_status(self, sample: Any) -> None:
        try:
            st = msgs.decode(sample.payload.to_bytes(), msgs.DOCK_STATUS)
        except msgs.MessageError:
            return
        with self.lock:
            goal = self.goal
            if goal is None or st.request_id != goal.request_id or goal.status in TERMINAL:
                return
            goal.heard, goal.retries, goal.phase = time.monotonic(), int(st.retries), st.phase
            started = goal.status == STATUS_ACCEPTED
            if started:
                goal.status = STATUS_EXECUTING
            ended = st.phase in (goal.action.success_phase, "failed")
        if ended:
            if st.phase == goal.action.success_phase:
                self._finish(goal, STATUS_SUCCEEDED, 0)
            else:
                status = STATUS_CANCELED if st.result_code == "cancelled" else STATUS_ABORTED
                self._finish(goal, status, nav2_error_code(st.result_code))
            return
        state = PHASE_STATE.get(st.phase)
        if state is not None and goal.action.feedback:
            elapsed = time.monotonic() - goal.accepted_t
            fb = msgs.make(
                msgs.DOCK_ROBOT_FEEDBACK,
                goal_id=_uuid(goal.goal_id),
                feedback=msgs.make(
                    "nav2_msgs/action/DockRobot_Feedback",
                    state=state,
                    docking_time=msgs.make(
                        "builtin_interfaces/msg/Duration",
                        sec=int(elapsed),
                        nanosec=int((elapsed % 1) * 1e9),
                    ),
                    num_retries=goal.retries,
                ),
            )
            self._publishers[(DOCK.name, "feedback")].put(msgs.serialize(fb, msgs.DOCK_ROBOT_FEEDBACK))
        if started:  # the goal status changes here once; dock/status arrives every control cycle
            self._publish_status()

    def _watch(self) -> None:
        """A goal whose controller is silent is aborted (999) and the stack told to cancel."""
        while not self._stop.wait(0.05):
            with self.lock:
                goal = self.goal
                if goal is None or goal.status in TERMINAL:
                    continue
                now = time.monotonic()
                lost = (goal.heard is None and now - goal.accepted_t > self.answer_s) or (
                    goal.heard is not None and now - goal.heard > self.silence_s
                )
            if lost:
                log.error("DockRobot: dock/status silent: controller lost; aborting the goal")
                self._command("cancel", goal.request_id)
                self._finish(goal, STATUS_ABORTED, UNKNOWN_ERROR)

    # --- helpers ---

    def _finish(self, goal: Goal, status: int, error_code: int) -> None:
        with self.lock:
            if goal.status in TERMINAL:
                return
            goal.status, goal.error_code = status, error_code
            waiting, goal.waiting = goal.waiting, []
        self._publish_status()
        for query in waiting:
            self._reply_result(query, goal, goal.action)
        log.info("DockRobot goal ended: status %d, error %d, retries %d", status, error_code, goal.retries)

    def _reply_result(self, query: Any, goal: Goal | None, spec: ActionSpec) -> None:
        fields = {
            "success": goal is not None and goal.status == STATUS_SUCCEEDED,
            "error_code": UNKNOWN_ERROR if goal is None else goal.error_code,
        }
        if spec.feedback:  # DockRobot's result counts the retries; UndockRobot's has no such field
            fields["num_retries"] = 0 if goal is None else goal.retries
        result = msgs.make(spec.result, **fields)
        status = 0 if goal is None else goal.status  # STATUS_UNKNOWN for a goal never seen
        response_type = spec.get_result[1]
        reply = msgs.make(response_type, status=status, result=result)
        try:
            query.reply(query.key_expr, msgs.serialize(reply, response_type))
        finally:
            query.drop()

    def _command(self, command: str, request_id: int) -> None:
        cmd = msgs.make(msgs.DOCK_COMMAND, header=time.time(), command=command, request_id=request_id)
        self._start.put(msgs.serialize(cmd, msgs.DOCK_COMMAND))

    def _publish_status(self) -> None:
        goal = self.goal
        if goal is None:
            return
        info = msgs.make("action_msgs/msg/GoalInfo", goal_id=_uuid(goal.goal_id), stamp=_time(time.time()))
        arr = msgs.make(
            msgs.GOAL_STATUS_ARRAY,
            status_list=[msgs.make("action_msgs/msg/GoalStatus", goal_info=info, status=goal.status)],
        )
        self._publishers[(goal.action.name, "status")].put(msgs.serialize(arr, msgs.GOAL_STATUS_ARRAY))

    def close(self) -> None:
        self._stop.set()
        self._watchdog.join(timeout=2.0)
        for e in self._entities:
            e.undeclare()
        for p in (self._start, *self._publishers.values()):
            p.undeclare()
