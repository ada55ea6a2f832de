"""Raw CAN frames over the node graph: a python-can bus whose frames travel as ``can_msgs/Frame``.

The SCOUT's CAN bus and the node that talks to it may live in different processes (the
simulated world answers as a virtual SCOUT; on the robot ros2_socketcan may own the adapter).
:class:`TopicCanBus` is a ``can.BusABC`` whose ``send`` publishes a frame on ``<channel>/to_can_bus``
(or ``from_can_bus`` for the device end) and whose ``recv`` returns the frames received on the
other topic, the convention of ros2_socketcan's ``socket_can_bridge``. Code written against
python-can (``ScoutBaseNode``) runs on it unchanged: the bytes on the carrier are the frame's
bytes, nothing is re-encoded.

The bus publishes and receives through a node's :class:`~bridge.node.NodeIO`, not a session of
its own, so frames obey the node runtime's rules: in lockstep a frame sent while handling tick k
is visible to the other end from tick k+1 on, exactly like any other message, and a run stays a
function of scenario and seed. In realtime every received frame is visible at the next poll.
"""

from __future__ import annotations

import collections
import logging
from typing import Any

import can

from bridge import messages as msgs
from bridge.node import Input, NodeIO, Output

log = logging.getLogger(__name__)

INTERFACE = "can_msgs"
HOST_TX, HOST_RX = "to_can_bus", "from_can_bus"  # as seen from the host (the robot computer)
RX_QUEUE = 512  # frames visible per step before the oldest drop (3 feedback frames every 20 ms)


def carrier_topics(channel: str, end: str = "host") -> tuple[str, str]:
    """(tx topic, rx topic) of one end: ``host`` sends on ``to_can_bus``, ``device`` on ``from_can_bus``.

    ``channel`` ``can0`` gives ``can0/to_can_bus`` in the robot's namespace; an absolute one gives
    absolute names: ``/`` is ros2_socketcan's own default, ``/to_can_bus`` and ``/from_can_bus``
    (its nodes started without a namespace), ``/can0`` gives ``/can0/to_can_bus``.
    """
    if end not in ("host", "device"):
        raise ValueError(f"carrier end must be 'host' or 'device', got {end!r}")
    if not channel or " " in channel or "//" in channel or (channel != "/" and channel.endswith("/")):
        raise ValueError(
            f"carrier channel must be a topic name such as 'can0', '/can0' or '/' (ros2_socketcan's "
            f"default names), got {channel!r}"
        )
    tx, rx = (HOST_TX, HOST_RX) if end == "host" else (HOST_RX, HOST_TX)
    base = "" if channel == "/" else channel
    return f"{base}/{tx}", f"{base}/{rx}"


def carrier_ports(channel: str, end: str = "host") -> tuple[Output, Input]:
    """The output and input a node needs to carry ``channel`` (declare them before its runtime exists)."""
    tx, rx = carrier_topics(channel, end)
    return Output(tx, msgs.CAN_FRAME, qos="command"), Input(rx, msgs.CAN_FRAME, queue_size=RX_QUEUE)


def frame_to_msg(frame: can.Message, stamp_s: float) -> Any:
    """python-can frame -> can_msgs/Frame (stamped with the sender's clock)."""
    return msgs.can_frame(
        stamp_s,
        frame.arbitration_id,
        bytes(frame.data[: frame.dlc]),
        is_extended=frame.is_extended_id,
        is_rtr=frame.is_remote_frame,
        is_error=frame.is_error_frame,
    )


def msg_to_frame(msg: Any, channel: str | None = None) -> can.Message:
    """can_msgs/Frame -> python-can frame; the stamp becomes ``timestamp`` (seconds)."""
    return can.Message(
        timestamp=msgs.stamp_s(msg.header),
        arbitration_id=int(msg.id),
        is_extended_id=bool(msg.is_extended),
        is_remote_frame=bool(msg.is_rtr),
        is_error_frame=bool(msg.is_error),
        dlc=int(msg.dlc),
        data=bytes(bytearray(msg.data)[: int(msg.dlc)]),
        channel=channel,
    )


class TopicCanBus(can.BusABC):
    """A python-can bus carried on node topics (see the module docstring).

    ``io`` is the owning node's :class:`NodeIO`; the node must declare :func:`carrier_ports`
    for the same channel and end. ``send`` never blocks and never fails for lack of a
    receiver: like a CAN controller with nobody on the bus, the frame is simply gone.
    """

    def __init__(self, channel: str, io: NodeIO, end: str = "host", **kwargs: Any):
        self.tx_topic, self.rx_topic = carrier_topics(channel, end)
        self.io = io
        self.channel_info = f"{INTERFACE}:{self.tx_topic} -> / <- {self.rx_topic}"
        self._pending: collections.deque[can.Message] = collections.deque()
        self.frames_sent = 0
        self.frames_received = 0
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.io.publish(self.tx_topic, frame_to_msg(msg, self.io.now))
        self.frames_sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # Non-blocking whatever the timeout: what is visible now is all there is until the node's
        # next step (waiting here would stall a lockstep tick that cannot advance meanwhile).
        if not self._pending:
            self._pending.extend(msg_to_frame(m, self.channel_info) for m in self.io.take(self.rx_topic))
        if not self._pending:
            return None, False
        self.frames_received += 1
        return self._pending.popleft(), False
