"""Reading a recording for ``cosim check-plans``: the strict reader and the first pass.

A recording (``cosim run``'s ``mcap/episode_NNN.mcap`` or ``cosim robot record``'s file) is read
twice, streamed: once here (:func:`scan_recording`) for the small topics (odometry, ground truth,
the policy's non-image inputs, the controller's phases) and the images' stamps, once more
(:func:`cosim.check_plans.feeding.frames_with_images`) for the camera images of the frames to
check. :class:`Track` holds a recorded path of poses; :class:`CheckPlansError` is the check's bad
input, raised by every module of the package.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
from collections import Counter, defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from bridge import messages as msgs
from bridge.record import McapError, NotMcapError, RecordedMessage, normalize_topic, read_mcap

log = logging.getLogger(__name__)

ODOM_TOPIC = "odom"
FILTERED_TOPIC = "odometry/filtered"
STATUS_TOPIC = "dock/status"
GROUND_TRUTH_TOPIC = "/sim/ground_truth"
EPISODE_TOPIC = "/sim/episode"


class CheckPlansError(ValueError):
    """Bad input: the message names the file, the topic or the argument and what is wrong."""


def read_recording(path: Path, topics: set[str] | None = None) -> Iterator[RecordedMessage]:
    """The messages of ``path`` (ROS topic names ``topics``, or all), in file order; a file that is
    missing, not an MCAP, cut short or damaged anywhere raises :class:`CheckPlansError`.

    Unlike the default of :func:`bridge.record.read_mcap`, which reads a crashed recorder's file up
    to its last complete chunk, a check of plans refuses an incomplete file: its end is what was
    driven.
    """
    if not path.is_file():
        raise CheckPlansError(f"{path}: no such recording")
    try:
        yield from read_mcap(path, topics, strict=True)
    except NotMcapError as err:
        raise CheckPlansError(str(err)) from None
    except McapError as err:
        raise CheckPlansError(f"{err}: a plan check needs the whole recording") from None
    except OSError as err:
        raise CheckPlansError(f"{path}: cannot read: {err.strerror or err}") from None


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * msgs.NANOSEC_PER_SEC + int(header.stamp.nanosec)


def _image_topics(topic: str) -> set[str]:
    """An image topic as recorded: raw, or as image_transport's compressed forms."""
    from bridge.image_transport import TRANSPORTS, transport_topic

    return {topic, *(transport_topic(topic, tr) for tr in TRANSPORTS)}


@dataclasses.dataclass
class Track:
    """Planar poses over time (stamps in s, increasing), interpolated between samples."""

    t: np.ndarray
    pose: np.ndarray  # (n, 3): x, y, yaw (yaw unwrapped along the track)

    @classmethod
    def from_samples(cls, samples: list[tuple[float, tuple[float, float, float]]]) -> Track:
        samples = sorted(dict(samples).items())  # one pose per stamp (the last recorded)
        t = np.array([s for s, _ in samples], dtype=np.float64)
        pose = np.array([p for _, p in samples], dtype=np.float64).reshape(-1, 3)
        pose[:, 2] = np.unwrap(pose[:, 2])
        return cls(t, pose)

    def pose_at(self, t: float) -> tuple[float, float, float] | None:
        """The pose at ``t`` (linear between the samples around it); None outside the track."""
        if len(self.t) == 0 or t < self.t[0] - 1e-9 or t > self.t[-1] + 1e-9:
            return None
        return tuple(float(np.interp(t, self.t, self.pose[:, k])) for k in range(3))

    def path_after(self, t: float) -> np.ndarray | None:
        """The poses from ``t`` on, in the robot frame at ``t`` (first row the origin), the
        stationary tail cut as for dataset labels; None when ``t`` is outside the track."""
        from bridge.geometry import poses_to_frame
        from cosim.dataset.generate import trim_trajectory

        origin = self.pose_at(t)
        if origin is None:
            return None
        later = self.pose[self.t > t + 1e-9]
        poses = np.concatenate([np.array([origin]), later])
        xy, yaw = poses_to_frame(origin, poses[:, :2], poses[:, 2])
        return trim_trajectory(np.column_stack([xy, yaw]))

    def motion_end(self) -> float:
        """When the robot last moved: the stamp of the first pose of the stationary tail."""
        from cosim.dataset.generate import trim_trajectory

        if len(self.t) == 0:
            return -math.inf
        return float(self.t[len(trim_trajectory(self.pose)) - 1])


#: Types the first pass does not keep (big, and never an input of the policy node but as images).
_HEAVY_TYPES = frozenset({msgs.POINTCLOUD2, msgs.SIM_STATE, msgs.IMU, msgs.IMAGE})


@dataclasses.dataclass
class Scan:
    """What the first pass over a recording keeps (everything but the camera images' pixels)."""

    path: Path
    counts: Counter  # messages per recorded topic (as recorded: .../compressed included)
    image_stamps: dict[str, set[int]]  # image topic (raw ROS name) -> stamps (ns) recorded on it
    small: dict[str, list[tuple[int, bytes]]]  # topic -> (stamp ns, CDR) of the small messages, sorted
    colour_topic: str
    odom: Track
    filtered: Track | None
    ground_truth: Track | None
    dock_world: tuple[float, float, float] | None
    phases: list[tuple[float, str]]  # (stamp s, phase) of the recorded dock/status
    simulation: bool

    @property
    def colour_stamps(self) -> list[int]:
        return sorted(self.image_stamps.get(self.colour_topic, ()))

    @property
    def t0(self) -> float:
        """The recording's first stamp of odometry or a colour frame (time 0 of the report)."""
        first = [float(self.odom.t[0])]
        if self.image_stamps.get(self.colour_topic):
            first.append(min(self.image_stamps[self.colour_topic]) / 1e9)
        return min(first)

    def phase_at(self, t: float) -> str | None:
        """The controller's recorded docking phase at ``t`` (None before its first status)."""
        k = bisect.bisect_right([p[0] for p in self.phases], t + 1e-9)
        return self.phases[k - 1][1] if k else None


def _decode(msg: RecordedMessage, msgtype: str, path: Path) -> Any | None:
    """The message as ``msgtype``, validated as a subscriber validates it; None for a message a
    subscriber would reject; CheckPlansError for a topic that holds another type."""
    if msg.msgtype and msg.msgtype != msgtype:
        raise CheckPlansError(f"{path}: {msg.topic} holds {msg.msgtype}, expected {msgtype}")
    try:
        return msgs.decode(msg.data, msgtype)
    except msgs.MessageError as err:
        log.debug("%s: %s at %d ns rejected: %s", path, msg.topic, msg.log_time_ns, err.reason)
        return None


def scan_recording(path: Path, namespace: str) -> Scan:
    """The first pass: odometry, ground truth, docking phases, every image's stamp and every small
    message (a policy node's non-image inputs among them)."""
    from bridge.image_transport import COMPRESSED_IMAGE, split_transport_topic
    from bridge.transport import resolve_key
    from policies.nodes import CAMERA_TOPICS

    def topic(name: str) -> str:
        return normalize_topic(resolve_key(name, namespace))

    colour_topic = topic(CAMERA_TOPICS["color"])
    odom_topic, status_topic = topic(ODOM_TOPIC), topic(STATUS_TOPIC)
    counts: Counter = Counter()
    rejected: Counter = Counter()
    image_stamps: dict[str, set[int]] = defaultdict(set)
    small: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    odom: list[tuple[float, tuple[float, float, float]]] = []
    truth: list[tuple[float, tuple[float, float, float]]] = []
    dock: tuple[float, float, float] | None = None
    phases: list[tuple[float, str]] = []
    for msg in read_recording(path):
        counts[msg.topic] += 1
        split = split_transport_topic(msg.topic) if msg.msgtype == COMPRESSED_IMAGE else None
        if split is not None or msg.msgtype == msgs.IMAGE:
            decoded = _decode(msg, msg.msgtype, path)
            if decoded is None:
                rejected[msg.topic] += 1
            else:
                image_stamps[msg.topic if split is None else split[0]].add(_stamp_ns(decoded.header))
            continue
        if msg.msgtype in _HEAVY_TYPES or "/msg/" not in msg.msgtype:  # JSON channels: events
            continue
        try:
            decoded = msgs.deserialize(msg.data, msg.msgtype)
        except (msgs.MessageError, KeyError):
            rejected[msg.topic] += 1
            continue
        header = getattr(decoded, "header", None)
        small[msg.topic].append((msg.log_time_ns if header is None else _stamp_ns(header), msg.data))
        if msg.topic == odom_topic:
            decoded = _decode(msg, msgs.ODOMETRY, path)
            if decoded is None:
                rejected[msg.topic] += 1
                continue
            x, y, yaw, _, _ = msgs.odometry_to_tuple(decoded)
            odom.append((msgs.stamp_s(decoded.header), (x, y, yaw)))
        elif msg.topic == GROUND_TRUTH_TOPIC:
            decoded = _decode(msg, msgs.GROUND_TRUTH, path)
            if decoded is None:
                rejected[msg.topic] += 1
                continue
            truth.append(
                (msgs.stamp_s(decoded.header), (decoded.robot_x, decoded.robot_y, decoded.robot_yaw))
            )
            dock = dock or (decoded.dock_x, decoded.dock_y, decoded.dock_yaw)
        elif msg.topic == status_topic:
            decoded = _decode(msg, msgs.DOCK_STATUS, path)
            if decoded is not None:
                phases.append((msgs.stamp_s(decoded.header), str(decoded.phase)))
    for t, n in sorted(rejected.items()):
        log.warning("%s: %d messages on %s are malformed (a live subscriber drops them too)", path, n, t)

    if not image_stamps.get(colour_topic):
        raise CheckPlansError(
            f"{path}: no camera frames: the recording holds nothing on {colour_topic} "
            f"(raw) or {colour_topic}/compressed"
        )
    if not odom:
        raise CheckPlansError(
            f"{path}: no odometry on {odom_topic}: the driven path the plans are compared with comes from it"
        )
    filtered = []
    for _, data in small.get(topic(FILTERED_TOPIC), []):
        try:
            m = msgs.decode(data, msgs.ODOMETRY)
        except msgs.MessageError:
            continue
        filtered.append((msgs.stamp_s(m.header), msgs.odometry_to_tuple(m)[:3]))
    return Scan(
        path=path,
        counts=counts,
        image_stamps=dict(image_stamps),
        small={k: sorted(v, key=lambda item: item[0]) for k, v in small.items()},
        colour_topic=colour_topic,
        odom=Track.from_samples(odom),
        filtered=Track.from_samples(filtered) if filtered else None,
        ground_truth=Track.from_samples(truth) if truth else None,
        dock_world=dock,
        phases=sorted(phases, key=lambda p: p[0]),
        simulation=bool(truth) or counts[EPISODE_TOPIC] > 0,
    )
