"""The recorder process: every topic of a run into one MCAP per episode.

It subscribes to everything under the run prefix, knows each key's ROS type from the
run's topic table (:func:`topic_types`) and rotates files on each ``sim/episode`` "begin".
Every message is recorded as the CDR bytes received, except camera images, which by default
are recorded compressed as ROS image_transport publishes them (colour JPEG on
``<topic>/compressed``, depth lossless PNG on ``<topic>/compressedDepth``,
:mod:`bridge.image_transport`); ``--images raw`` records them as received too.
Files are chunked and compressed; a recorder killed with SIGKILL leaves each file readable
up to its last finished chunk (see :mod:`bridge.record`).

Zenoh's callback threads only queue a sample (:class:`SampleQueue`); one writer thread
compresses and writes. In lockstep every put is lossless (BLOCK), so a callback that spent
20 ms on a PNG would hold up the camera's publisher and with it the whole tick.
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from bridge import messages as msgs
from bridge.image_transport import COMPRESSED_IMAGE, DEFAULT_JPEG_QUALITY, compress_image, transport_topic
from bridge.process import ProcessPresence, StopFlag
from bridge.record import McapRecorder
from bridge.transport import ZenohTransport
from bridge.zenoh_config_file import ZENOH_CONFIG_HELP, ZenohConfigError, overlay_from_arg

if TYPE_CHECKING:
    from bridge.live import FoxgloveLive

log = logging.getLogger(__name__)

# Robot topics relative to the namespace, sim topics absolute (docs/architecture.md, "Messages and keys").
ROBOT_TOPICS = {
    "camera/color/image_raw": msgs.IMAGE,
    "camera/color/camera_info": msgs.CAMERA_INFO,
    "camera/aligned_depth_to_color/image_raw": msgs.IMAGE,
    "camera/aligned_depth_to_color/camera_info": msgs.CAMERA_INFO,
    "livox/lidar": msgs.POINTCLOUD2,
    "livox/imu": msgs.IMU,
    "odom": msgs.ODOMETRY,
    "odometry/filtered": msgs.ODOMETRY,
    "cmd_vel": msgs.TWIST,
    "dock/plan": msgs.PATH,
    "dock/start": msgs.DOCK_COMMAND,
    "dock/status": msgs.DOCK_STATUS,
    "dock/policy_event": msgs.STRING,
    "oracle/dock_pose": msgs.POSE_STAMPED,
    "battery_state": msgs.BATTERY_STATE,
    "base/state": msgs.STRING,
    "estop": msgs.BOOL,
    # The CAN base's raw frames (cosim run --base can; ros2_socketcan's topic names).
    "can0/to_can_bus": msgs.CAN_FRAME,
    "can0/from_can_bus": msgs.CAN_FRAME,
}
SIM_TOPICS = {
    "sim/clock": msgs.CLOCK,
    "sim/state": msgs.SIM_STATE,
    "sim/ground_truth": msgs.GROUND_TRUTH,
    "sim/episode": msgs.EPISODE_CONTROL,
    "sim/events": msgs.EVENT,
}


def topic_types(namespace: str) -> dict[str, str]:
    table = {f"{namespace}/{k}": v for k, v in ROBOT_TOPICS.items()}
    table.update(SIM_TOPICS)
    return table


IMAGE_RECORDING = ("compressed", "raw")


class EpisodeRecorder:
    """One MCAP per episode (``out_dir`` None: none) and, optionally, the same messages live.

    ``images``: ``compressed`` records every ``sensor_msgs/Image`` topic as image_transport's
    compressed form instead (an encoding it cannot compress stays raw); ``raw`` records it as
    received. The live view always gets the raw messages, as a live ROS subscriber would.
    """

    def __init__(
        self,
        out_dir: Path | None,
        namespace: str = "scout",
        prefix: str = "",
        skip: tuple[str, ...] = (),
        live: FoxgloveLive | None = None,
        images: str = "compressed",
        jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    ):
        if images not in IMAGE_RECORDING:
            raise ValueError(f"images: expected one of {', '.join(IMAGE_RECORDING)}, got {images!r}")
        self.out_dir = out_dir
        self.live = live
        self.types = topic_types(namespace)
        self.prefix = prefix.strip("/")
        self.skip = set(skip)
        self.images = images
        self.jpeg_quality = int(jpeg_quality)
        self.lock = threading.Lock()
        self.rec: McapRecorder | None = None
        self.episode = -1
        self.counts: dict[str, int] = {}
        self._kept_raw: set[str] = set()

    def _open(self, episode: int) -> None:
        if self.rec is not None:
            self.rec.close()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.rec = McapRecorder(self.out_dir / f"episode_{episode:03d}.mcap")
        self.rec.add_metadata("recording", {"images": self.images, "jpeg_quality": self.jpeg_quality})
        self.episode = episode

    def _compressed(self, key: str, msgtype: str, payload: bytes) -> tuple[str, str, bytes]:
        """The (key, type, bytes) to record for an image in compressed mode."""
        try:
            frame = compress_image(payload, jpeg_quality=self.jpeg_quality)
        except msgs.MessageError as err:
            frame = None
            reason = str(err)
        else:
            reason = "its encoding has no lossless or JPEG transport"
        if frame is None:
            if key not in self._kept_raw:  # once per topic: a camera does not change encoding
                self._kept_raw.add(key)
                log.warning("%s: recorded raw (%s)", key, reason)
            return key, msgtype, payload
        return transport_topic(key, frame.transport), COMPRESSED_IMAGE, frame.cdr

    def on_sample(self, key: str, payload: bytes, received_ns: int | None = None) -> None:
        """Records (and forwards live) one sample; ``received_ns``: when it arrived (default now)."""
        if self.prefix:
            if not key.startswith(self.prefix + "/"):
                return
            key = key[len(self.prefix) + 1 :]
        msgtype = self.types.get(key)
        if msgtype is None or key in self.skip:
            return
        now_ns = time.time_ns() if received_ns is None else received_ns
        if self.live is not None:
            try:
                self.live.forward(key, msgtype, payload, now_ns)
            except Exception:  # a viewer problem must never cost the recording
                log.exception("live view: could not forward %s; live view stopped", key)
                self.live = None
        with self.lock:
            if key == "sim/episode":
                try:
                    ep = msgs.deserialize(payload, msgtype)
                except msgs.MessageError:
                    return
                if ep.command == "begin" and self.out_dir is not None:
                    self._open(int(ep.episode))
            if self.rec is None:
                return
            if self.images == "compressed" and msgtype == msgs.IMAGE:
                key, msgtype, payload = self._compressed(key, msgtype, payload)
            self.rec.write(key, msgtype, payload, log_time_ns=now_ns, publish_time_ns=now_ns)
            self.counts[key] = self.counts.get(key, 0) + 1

    def close(self) -> None:
        with self.lock:
            if self.rec is not None:
                self.rec.close()
                self.rec = None


class SampleQueue:
    """Hands samples from Zenoh's callback threads to one writer thread, in arrival order.

    ``submit`` stamps the arrival time (the message's log time) and returns at once unless
    ``max_pending`` samples wait: then it blocks, which slows the publishers down instead of
    dropping messages (a recording is lossless, as lockstep transport is).
    """

    def __init__(self, handle: Callable[[str, bytes, int], None], max_pending: int = 1024):
        self._handle = handle
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(maxsize=max_pending)
        self.max_backlog = 0
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    def submit(self, key: str, payload: bytes) -> None:
        self._queue.put((key, payload, time.time_ns()))
        self.max_backlog = max(self.max_backlog, self._queue.qsize())

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            try:
                self._handle(*item)
            except Exception:  # one bad sample must not end the recording
                log.exception("recorder: could not record a sample on %s", item[0])

    def close(self) -> None:
        """Writes what is still queued, then stops the writer thread."""
        self._queue.put(None)
        self._thread.join()


def _start_live(port: int, any_port: bool, url_file: str | None):
    from bridge.live import FoxgloveLive

    try:
        live = FoxgloveLive(port)
    except RuntimeError as err:  # the SDK's bind error: the port is taken
        if not any_port:
            raise
        log.warning("live view: port %d unavailable (%s); serving on a free port", port, err)
        live = FoxgloveLive(0)
    if url_file:
        tmp = Path(url_file).with_suffix(".tmp")
        tmp.write_text(f"ws://127.0.0.1:{live.port}\n")
        tmp.replace(url_file)  # whole or absent: the reader never sees half a URL
    return live


def main(argv: list[str] | None = None) -> int:
    from bridge.malloc import tune_malloc

    tune_malloc()
    parser = argparse.ArgumentParser(description="Record every topic of a run into one MCAP per episode.")
    parser.add_argument("--out", required=True, help="folder for episode_NNN.mcap")
    parser.add_argument("--namespace", default="scout", help="robot namespace of the run's topics")
    parser.add_argument("--skip", action="append", default=[], help="key to leave out (e.g. big images)")
    parser.add_argument("--connect", action="append", default=[], help="Zenoh router endpoint to join")
    parser.add_argument("--prefix", default="", help="run prefix in front of every key")
    parser.add_argument("--seed", type=int, default=0, help="the run's seed (accepted like every node's)")
    parser.add_argument(
        "--images",
        choices=IMAGE_RECORDING,
        default="compressed",
        help="camera images as image_transport's compressed forms (colour JPEG, depth lossless PNG) "
        "or raw sensor_msgs/Image as received",
    )
    parser.add_argument(
        "--jpeg-quality",
        type=int,
        default=DEFAULT_JPEG_QUALITY,
        help="JPEG quality (1-100) of compressed colour images",
    )
    parser.add_argument(
        "--live-port",
        type=int,
        default=None,
        help="also serve the messages to Foxglove on ws://127.0.0.1:PORT (0: any free port)",
    )
    parser.add_argument(
        "--live-any-port",
        action="store_true",
        help="when --live-port is taken (another run's live view), serve on a free port instead",
    )
    parser.add_argument(
        "--live-url-file",
        default=None,
        help="write the live view's ws:// URL here once it serves (the port it really got)",
    )
    parser.add_argument("--no-mcap", action="store_true", help="live view only: write no MCAP")
    parser.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_CONFIG_HELP)
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        overlay = overlay_from_arg(args.zenoh_config, args.connect)
    except ZenohConfigError as err:
        log.error("recorder: --zenoh-config %s", err)
        return 2
    stop = StopFlag()
    stop.install_signal_handlers()
    transport = ZenohTransport.open(args.connect, prefix=args.prefix, overlay=overlay)
    live = None
    if args.live_port is not None:
        live = _start_live(args.live_port, args.live_any_port, args.live_url_file)
    out = None if args.no_mcap else Path(args.out)
    rec = EpisodeRecorder(
        out,
        args.namespace,
        args.prefix,
        tuple(args.skip),
        live=live,
        images=args.images,
        jpeg_quality=args.jpeg_quality,
    )
    samples = SampleQueue(rec.on_sample)
    sub = transport.session.declare_subscriber(
        f"{args.prefix}/**" if args.prefix else "**",
        lambda s: samples.submit(str(s.key_expr), s.payload.to_bytes()),
    )
    presence = ProcessPresence(transport, "recorder")
    stop.event.wait()
    sub.undeclare()
    samples.close()
    log.info("recorder: at most %d samples waited for the writer", samples.max_backlog)
    rec.close()
    if live is not None:
        live.close()
    presence.close()
    transport.close()
    log.info("recorder stopped: %s", rec.counts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
