"""Live view for Foxglove: the run's CDR messages on a foxglove-sdk WebSocket server (localhost).

The recorder process (``runtime.recorder --live-port P``, started by ``cosim run --live``)
forwards every topic it records, as received (CDR bytes, ``ros2msg`` schemas from the same
typestore the MCAP files use), so Foxglove's "Open connection" -> ``ws://localhost:P`` shows
the same topics, types and payloads as the recording opened later. The server only binds to
127.0.0.1 unless told otherwise.

``foxglove-sdk`` is the optional ``live`` extra (``pip install -e .[live]``): it is imported
when a live view is asked for, and its absence is reported with that command.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from bridge.record import default_typestore, normalize_msgtype, normalize_topic, ros2msg_text

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765


def import_foxglove() -> Any:
    try:
        import foxglove
    except ImportError as exc:  # the optional extra
        raise RuntimeError(
            "live view: foxglove-sdk is not installed (pip install -e '.[live]' or pip install foxglove-sdk)"
        ) from exc
    return foxglove


class FoxgloveLive:
    """A foxglove-sdk WebSocket server with one CDR channel per topic, created on first message."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "cosim") -> None:
        fg = import_foxglove()
        self._fg = fg
        self._context = fg.Context()  # not the SDK's global one: two live views in one process stay apart
        self.server = fg.start_server(name=name, host=host, port=int(port), context=self._context)
        self.port = int(self.server.port)
        self._store = default_typestore()
        self._channels: dict[str, Any] = {}
        self._schemas: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.forwarded = 0
        log.info("live view: Foxglove WebSocket server on ws://%s:%d", host, self.port)

    def _schema(self, msgtype: str) -> Any:
        schema = self._schemas.get(msgtype)
        if schema is None:
            text = ros2msg_text(self._store, msgtype)
            schema = self._fg.Schema(name=normalize_msgtype(msgtype), encoding="ros2msg", data=text.encode())
            self._schemas[msgtype] = schema
        return schema

    def forward(self, topic: str, msgtype: str, payload: bytes, log_time_ns: int) -> None:
        """Send one message's CDR bytes on ``topic`` (ROS form, leading ``/``) to connected clients."""
        topic = normalize_topic(topic)
        with self._lock:
            ch = self._channels.get(topic)
            if ch is None:
                ch = self._fg.Channel(
                    topic, schema=self._schema(msgtype), message_encoding="cdr", context=self._context
                )
                self._channels[topic] = ch
        ch.log(payload, log_time=int(log_time_ns))
        self.forwarded += 1

    @property
    def topics(self) -> list[str]:
        with self._lock:
            return sorted(self._channels)

    def close(self) -> None:
        try:
            self.server.stop()
        finally:
            with self._lock:
                for ch in self._channels.values():
                    ch.close()
                self._channels.clear()

    def __enter__(self) -> FoxgloveLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
