"""Hardware adapters: the processes that replace simulated boxes on the real robot.

``scout_can``: AgileX SCOUT Mini protocol v2 over CAN (python-can) and the base adapter node
that publishes ``odom`` and obeys ``cmd_vel``. ``fake_scout``: a simulated base firmware on a
python-can bus for tests and bench checks. Nothing here imports ``cosim`` or ``mujoco``.
"""

from bridge.hardware.scout_can import ProtocolError, ScoutBaseNode, ScoutCanProtocol

__all__ = ["ProtocolError", "ScoutBaseNode", "ScoutCanProtocol"]
