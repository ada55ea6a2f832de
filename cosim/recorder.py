"""The recorder process: every topic's CDR bytes, as received, into one MCAP per episode.

It subscribes to everything under the run prefix, knows each key's ROS type from the
run's topic table (:data:`TOPIC_TYPES`) and rotates files on each ``sim/episode`` "begin".
Files are chunked and compressed; a recorder killed with SIGKILL leaves each file readable
up to its last finished chunk (see :mod:`bridge.record`).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from bridge import messages as msgs
from bridge.process import ProcessPresence, StopFlag
from bridge.record import McapRecorder
from bridge.transport import ZenohTransport

if TYPE_CHECKING:
    from bridge.live import FoxgloveLive

log = logging.getLogger(__name__)

# Robot topics relative to the namespace, sim topics absolute (ARCHITECTURE.md table).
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


class EpisodeRecorder:
    """One MCAP per episode (``out_dir`` None: none) and, optionally, the same messages live."""

    def __init__(
        self,
        out_dir: Path | None,
        namespace: str = "scout",
        prefix: str = "",
        skip: tuple[str, ...] = (),
        live: FoxgloveLive | None = None,
    ):
        self.out_dir = out_dir
        self.live = live
        self.types = topic_types(namespace)
        self.prefix = prefix.strip("/")
        self.skip = set(skip)
        self.lock = threading.Lock()
        self.rec: McapRecorder | None = None
        self.episode = -1
        self.counts: dict[str, int] = {}

    def _open(self, episode: int) -> None:
        if self.rec is not None:
            self.rec.close()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.rec = McapRecorder(self.out_dir / f"episode_{episode:03d}.mcap")
        self.episode = episode

    def on_sample(self, key: str, payload: bytes) -> None:
        if self.prefix:
            if not key.startswith(self.prefix + "/"):
                return
            key = key[len(self.prefix) + 1 :]
        msgtype = self.types.get(key)
        if msgtype is None or key in self.skip:
            return
        now_ns = time.time_ns()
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
            stamp_ns = now_ns
            self.rec.write(key, msgtype, payload, log_time_ns=now_ns, publish_time_ns=stamp_ns)
            self.counts[key] = self.counts.get(key, 0) + 1

    def close(self) -> None:
        with self.lock:
            if self.rec is not None:
                self.rec.close()
                self.rec = None


def main(argv: list[str] | None = None) -> int:
    from bridge.malloc import tune_malloc

    tune_malloc()
    parser = argparse.ArgumentParser(description="Record every topic of a run into one MCAP per episode.")
    parser.add_argument("--out", required=True)
    parser.add_argument("--namespace", default="scout")
    parser.add_argument("--skip", action="append", default=[], help="key to leave out (e.g. big images)")
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--prefix", default="")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--live-port",
        type=int,
        default=None,
        help="also serve the messages to Foxglove on ws://127.0.0.1:PORT",
    )
    parser.add_argument("--no-mcap", action="store_true", help="live view only: write no MCAP")
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    stop = StopFlag()
    stop.install_signal_handlers()
    transport = ZenohTransport.open(args.connect, prefix=args.prefix)
    live = None
    if args.live_port is not None:
        from bridge.live import FoxgloveLive

        live = FoxgloveLive(args.live_port)
    out = None if args.no_mcap else Path(args.out)
    rec = EpisodeRecorder(out, args.namespace, args.prefix, tuple(args.skip), live=live)
    sub = transport.session.declare_subscriber(
        f"{args.prefix}/**" if args.prefix else "**",
        lambda s: rec.on_sample(str(s.key_expr), s.payload.to_bytes()),
    )
    presence = ProcessPresence(transport, "recorder")
    stop.event.wait()
    sub.undeclare()
    rec.close()
    if live is not None:
        live.close()
    presence.close()
    transport.close()
    log.info("recorder stopped: %s", rec.counts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
