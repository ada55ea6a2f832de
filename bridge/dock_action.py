"""The wire of Nav2's ``DockRobot`` action over Zenoh: its keys, ids, states and codes.

The action ``/<namespace>/dock_robot`` on the keys zenoh-bridge-ros2dds gives a ROS 2 action
(``<ns>/dock_robot/_action/{send_goal,get_result,cancel_goal}`` queryables,
``.../{feedback,status}`` publications), CDR as ROS 2 sends it. The server is
:class:`policies.control.docking_action.DockingActionServer`; ``cosim robot dock`` is a client.
"""

from __future__ import annotations

import numpy as np

from bridge import messages as msgs
from bridge.transport import resolve_key

ACTION = "dock_robot"

# action_msgs/msg/GoalStatus
STATUS_UNKNOWN, STATUS_ACCEPTED, STATUS_EXECUTING, STATUS_CANCELING = 0, 1, 2, 3
STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
TERMINAL = (STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED)
STATUS_NAMES = {
    0: "unknown",
    1: "accepted",
    2: "executing",
    3: "canceling",
    4: "succeeded",
    5: "canceled",
    6: "aborted",
}
# nav2_msgs/action/DockRobot feedback states
FEEDBACK_NAMES = {
    0: "NONE",
    1: "NAV_TO_STAGING_POSE",
    2: "INITIAL_PERCEPTION",
    3: "CONTROLLING",
    4: "WAIT_FOR_CHARGE",
    5: "RETRY",
}
# nav2_msgs/action/DockRobot result error codes
ERROR_NAMES = {
    0: "NONE",
    901: "DOCK_NOT_IN_DB",
    902: "DOCK_NOT_VALID",
    903: "FAILED_TO_STAGE",
    904: "FAILED_TO_DETECT_DOCK",
    905: "FAILED_TO_CONTROL",
    906: "FAILED_TO_CHARGE",
    999: "UNKNOWN",
}
UNKNOWN_ERROR = 999


UNDOCK_ACTION = "undock_robot"


def action_key(part: str, namespace: str = "scout", prefix: str = "", action: str = ACTION) -> str:
    """The Zenoh key of one part (``send_goal``, ``feedback``, ...) of an action (``dock_robot``
    or ``undock_robot``)."""
    return resolve_key(f"{action}/_action/{part}", namespace, prefix)


def request_id_of(goal_id: bytes) -> int:
    """The docking stack's request id (``dock/start``) for a goal: its id's first four bytes, never 0."""
    return int.from_bytes(bytes(goal_id[:4]), "little") & 0x7FFFFFFF or 1


def uuid_msg(goal_id: bytes):
    """unique_identifier_msgs/UUID of 16 bytes."""
    return msgs.make("unique_identifier_msgs/msg/UUID", uuid=np.frombuffer(bytes(goal_id), np.uint8).copy())


def time_msg(t: float):
    """builtin_interfaces/Time of a float stamp."""
    sec = int(t)
    return msgs.make("builtin_interfaces/msg/Time", sec=sec, nanosec=int((t - sec) * 1e9))
