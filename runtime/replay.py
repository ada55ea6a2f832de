"""``cosim replay``: publish an MCAP recording back onto Zenoh at its recorded timing.

Each message goes out on the Zenoh key of its topic (``/scout/odom`` -> ``scout/odom``,
with ``--prefix run7`` -> ``run7/scout/odom``), as the CDR bytes that were recorded, so
every node and tool that reads the live topics reads the replay unchanged. The gaps
between messages follow the recording's ``log_time`` differences divided by ``speed``;
the schedule is kept against one start time, so a slow put does not shift the rest.
JSON-encoded channels (fault and run events) are published too, as recorded.

A recording with compressed camera images (``sensor_msgs/CompressedImage`` on
``<image topic>/compressed`` and ``/compressedDepth``, the recorder's default) is published
as a live run published it: each image decompressed into a raw ``sensor_msgs/Image`` on its
original topic (colour close to the original, JPEG being lossy; depth bit for bit), so the
nodes downstream see the same messages as live. ``as_recorded=True`` publishes the
compressed messages on their own topics instead. ``keys`` naming an image topic also select
its compressed forms.

Without ``--connect`` the replay opens its own Zenoh **router** on a free loopback port and
logs its endpoint (``replay: router listening on tcp/127.0.0.1:PORT``); other processes
join it with ``--connect tcp/127.0.0.1:PORT`` (e.g. ``python -m bridge.process ...
--connect ...``). Subscribers must be declared before the replay starts sending; with an
own router the replay therefore waits ``wait_s`` (default 2 s) after opening it. With
``--connect`` it is a client of that router (a running ``cosim run``, ``zenohd``).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from bridge import messages as msgs
from bridge.image_transport import COMPRESSED_IMAGE, TRANSPORTS, decompress_image, split_transport_topic
from bridge.record import RecordedMessage, check_mcap, normalize_topic, read_mcap
from bridge.transport import listening_endpoints, local_endpoint, open_client, zenoh_config
from bridge.zenoh_config_file import load_zenoh_overlay

log = logging.getLogger(__name__)


def topic_key(topic: str, prefix: str = "") -> str:
    """``/scout/odom`` -> ``scout/odom`` (``prefix/scout/odom``): the live key of a recorded topic."""
    key = normalize_topic(topic).lstrip("/")
    return f"{prefix.strip('/')}/{key}" if prefix.strip("/") else key


def live_form(msg: RecordedMessage) -> tuple[str, bytes] | None:
    """(topic, CDR bytes) as a live run published ``msg``: a compressed camera image becomes the
    raw Image on its original topic; anything else is returned as recorded. None: the
    compressed image cannot be decoded (logged)."""
    split = split_transport_topic(msg.topic) if msg.msgtype == COMPRESSED_IMAGE else None
    if split is None:
        return msg.topic, msg.data
    base, transport = split
    try:
        return base, decompress_image(msg.data, transport)
    except msgs.MessageError as err:
        log.warning("replay: %s at %d ns not published: %s", msg.topic, msg.log_time_ns, err)
        return None


def _retimed(
    msg: RecordedMessage, topic: str, data: bytes, offset_s: float | None
) -> tuple[bytes, float | None, float | None]:
    """``data`` with its header stamp moved by ``offset_s`` (fixed on the first stamped message),
    the offset, and the stamp as recorded (None: the message has no header)."""
    msgtype = msgs.IMAGE if topic != msg.topic and msg.msgtype == COMPRESSED_IMAGE else msg.msgtype
    if not msgtype or "/msg/" not in msgtype:  # JSON channels (events) carry no header
        return data, offset_s, None
    try:
        decoded = msgs.deserialize(data, msgtype)
    except (msgs.MessageError, KeyError):
        return data, offset_s, None  # forwarded as recorded: the receiver counts the rejection
    header = getattr(decoded, "header", None)
    if header is None:
        return data, offset_s, None
    stamp = msgs.stamp_s(header)
    if offset_s is None:
        offset_s = time.time() - stamp
    header.stamp = msgs.time_msg(stamp + offset_s)
    return msgs.serialize(decoded, msgtype), offset_s, stamp


def _with_transports(keys: list[str]) -> list[str]:
    """The topics ``keys`` plus the compressed forms of each (an image topic's recording)."""
    return [t for k in keys for t in (k, *(f"{normalize_topic(k)}/{tr}" for tr in TRANSPORTS))]


def first_image(path: str | Path, topic: str) -> np.ndarray | None:
    """The first frame of the image topic ``topic`` in a recording (raw or compressed), as an
    H x W x 3 RGB array; None when the recording has none.

    Reads only up to that frame (the file is streamed), so it costs a chunk or two, not the file.
    """
    for msg in read_mcap(path, _with_transports([topic])):
        live = live_form(msg)
        if live is None:
            continue
        try:
            image = msgs.deserialize(live[1], msgs.IMAGE)
            pixels = msgs.image_to_array(image)
        except msgs.MessageError as err:
            log.debug("%s: %s frame skipped: %s", path, topic, err)
            continue
        if image.encoding == "bgr8":
            return np.ascontiguousarray(pixels[..., ::-1])
        if image.encoding == "mono8":
            return np.repeat(pixels[..., None], 3, axis=2)
        if image.encoding == "rgb8":
            return np.array(pixels)
        log.debug("%s: %s is %s, not a colour image", path, topic, image.encoding)
        return None
    return None


def replay(
    file: str | Path,
    keys: Iterable[str] | None = None,
    connect: Iterable[str] = (),
    speed: float = 1.0,
    prefix: str = "",
    *,
    session=None,
    wait_s: float = 2.0,
    as_recorded: bool = False,
    retime: bool = False,
    zenoh_config_file: str | Path | None = None,
) -> int:
    """Publishes ``file`` (or only the topics ``keys``, ROS names or Zenoh keys); returns the
    number of messages published.

    ``session``: an open Zenoh session to publish on (tests, embedding); otherwise one is
    opened as a client of ``connect`` or, when ``connect`` is empty, as a router on a free
    loopback port. ``wait_s``: pause between opening an own router and the first message,
    so that subscribers can connect. ``as_recorded``: publish compressed camera images as
    they are in the file instead of decompressing them onto their original topics.
    ``retime``: shift every header stamp by one offset so that the first stamped message is
    stamped "now" (the host's clock, as a live driver stamps): a recording made in simulation
    (stamps from 0) then passes the staleness and clock checks of nodes running in realtime.
    The schedule then follows the header stamps instead of the log times: each stamped message
    goes out when its new stamp comes due (divided by ``speed``), an unstamped one with the
    message before it. A lockstep run's log times are the wall-clock times of a run slower (or
    faster) than realtime; its stamps are the simulated time, the sensors' real rates.

    ``zenoh_config_file``: a Zenoh configuration file merged over the built-in one (e.g. the
    ``operator`` identity of docs/security.md); raises ZenohConfigError when it is bad.
    """
    import zenoh

    path = Path(file)
    if not path.is_file():
        raise FileNotFoundError(f"replay: no such recording: {path}")
    if not speed > 0:
        raise ValueError(f"replay: speed must be > 0, got {speed}")
    wanted = None if not keys else list(keys)
    selected = wanted if wanted is None or as_recorded else _with_transports(wanted)
    connect = list(connect)
    overlay = load_zenoh_overlay(zenoh_config_file) if zenoh_config_file else None
    check_mcap(path)  # an empty or foreign file: refused before a session opens
    own = session is None
    if own:
        if connect:
            session = open_client(connect, "replay", overlay)
            log.info("replay: client of %s", ", ".join(connect))
        else:
            # Port 0, read back once bound: no other process can take the port in between.
            session = zenoh.open(
                zenoh_config(mode="router", listen=["tcp/127.0.0.1:0"], overlay=overlay, adminspace=True)
            )
            endpoint = local_endpoint(listening_endpoints(session))
            log.info("replay: router listening on %s (join with --connect %s)", endpoint, endpoint)
            time.sleep(wait_s)
    publishers: dict[str, object] = {}
    count = 0
    t_first: int | None = None
    wall0 = 0.0
    offset_s: float | None = None
    stamp_first: float | None = None  # retime: the schedule's origin in recorded stamps
    due = 0.0
    try:
        for msg in read_mcap(path, selected):
            if t_first is None:
                t_first, wall0 = msg.log_time_ns, time.monotonic()
            # Decoded (and retimed) before the wait, so a frame's decoding time does not delay it.
            out = (msg.topic, msg.data) if as_recorded else live_form(msg)
            stamp = None
            if out is not None and retime:
                data, offset_s, stamp = _retimed(msg, out[0], out[1], offset_s)
                out = (out[0], data)
            if not retime:
                due = wall0 + (msg.log_time_ns - t_first) * 1e-9 / speed
            elif stamp is not None:
                if stamp_first is None:
                    stamp_first, wall0 = stamp, time.monotonic()
                due = wall0 + (stamp - stamp_first) / speed
            left = due - time.monotonic()
            if left > 0:
                time.sleep(left)
            if out is None:
                continue
            topic, data = out
            key = topic_key(topic, prefix)
            pub = publishers.get(key)
            if pub is None:
                # Lossless and in order, as a recording is meant to be read back.
                pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                publishers[key] = pub
            pub.put(data)
            count += 1
    finally:
        for pub in publishers.values():
            with contextlib.suppress(Exception):  # already gone with the session
                pub.undeclare()
        if own:
            session.close()
    if count == 0:
        log.warning("replay: %s had no messages%s", path, f" on {wanted}" if wanted else "")
    log.info("replay: published %d messages from %s", count, path)
    return count
