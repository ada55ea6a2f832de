"""``cosim check-plans``: a policy's plans on a recording's camera frames, against what was driven.

The sim-to-real plan check. A recording (``cosim run``'s ``mcap/episode_NNN.mcap`` or
``cosim robot record``'s file) is read twice, streamed: once for the small topics (odometry,
ground truth, the policy's non-image inputs, the controller's phases) and the images' stamps,
once more for the camera images of the frames to check. Every ``every``-th colour frame
goes through the policy, and each plan is compared with

- ``odom``: the path the robot then drove by its wheel odometry (``scout/odom``),
- ``filtered``: the same by the controller's EKF (wheel odometry and gyro,
  ``scout/odometry/filtered``), the estimate the controller tracks the plan with,
- ``ground_truth``: the same from the simulator's true pose (``sim/ground_truth``), where the
  recording has it,
- ``expert``: the plan of Virtual Point Guidance (:func:`policies.expert.vpg.plan_vpg`, the
  expert's default configuration) from the true robot and dock poses, where they are known.

**The planner is the policy node's.** The check builds :class:`policies.nodes.PolicyNode` for the
policy (the registry's preflight first, then its planner, checkpoint loading included) and runs it
in a :class:`bridge.node.NodeRuntime` on an in-memory bus. It publishes the recorded bytes on the
node's input keys (compressed camera images decompressed to the raw ``sensor_msgs/Image`` the live
topic carried, as ``cosim replay`` does), so every message is decoded and validated as a live
subscriber decodes it, and ``camera_info``, depth and staleness are handled by the node's own
code. For each checked frame the node sees every recorded message of its non-image inputs
stamped up to the frame, the colour frame with the aligned depth image stamped nearest to it
(:func:`pair_images`), and a docking request whose ``dock/status`` asks for a new plan (phase
``waiting_for_plan``, ``plan_request`` counting up): each plan is what the policy plans when asked
at that frame. Planners that keep state between frames (the marker baseline's filter) keep it
across the checked frames, as within one docking request.

**What is compared.** A plan on ``dock/plan`` is in ``base_link`` at its stamp (the colour frame's
for camera policies, the oracle message's for the expert); the driven path is every odometry (or
ground-truth) pose after that stamp, expressed in the robot frame at the stamp (interpolated
between samples), its stationary tail cut as the dataset's labels are
(:func:`cosim.dataset.generate.trim_trajectory`). The plan, the driven path and the expert's plan are each
resampled with :func:`learning.data.resample_path` to the plan's number of poses after its start
pose: evenly in the combined length ``|dp| + 0.3 m/rad * |dyaw|``, the start excluded, the last
point on the path's end, exactly as dataset labels are made from a driven trajectory. Per frame
and reference: the paper's L2 Dis (mean point distance), the largest point distance, FDPE (final
position error), FDOE (final heading error) and AER (mean heading error), computed by
:func:`learning.metrics.sample_metrics`.

Each plan is the whole docking path from the frame's pose, so the expert's plan from a frame
past its virtual docking point goes back to that point (the live expert re-plans differently
there, :func:`policies.nodes.replan_from`); frames late in the approach therefore differ from the
driven path by design, and the report gives the errors per docking phase as well.

Frames the check does not plan: after the robot's last motion (nothing was driven after them) and
before the first odometry message. Bad input (:class:`CheckPlansError`, exit 2): a missing,
truncated or damaged file, no colour frames, no odometry, a topic the policy's node needs missing
from the recording, an unknown policy or arguments it refuses.
"""

from __future__ import annotations

import bisect
import dataclasses
import json
import logging
import math
import sys
from collections import Counter, defaultdict
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bridge import messages as msgs
from bridge.record import McapError, RecordedMessage, normalize_topic, read_mcap

log = logging.getLogger(__name__)

OUT_JSON = "check_plans.json"
OUT_MD = "check_plans.md"
ERRORS_PLOT = "plots/errors.png"
OVERLAY_PLOT = "plots/overlay.png"
#: The references a plan is compared with, in the report's order.
REFERENCES = ("odom", "filtered", "ground_truth", "expert")
REFERENCE_LABELS = {
    "odom": "driven (wheel odometry)",
    "filtered": "driven (EKF)",
    "ground_truth": "driven (ground truth)",
    "expert": "expert (VPG, true dock pose)",
}
#: Per-frame errors: (key, label in the report, unit).
METRICS = (
    ("l2_m", "L2 Dis", "m"),
    ("max_m", "max dist", "m"),
    ("fdpe_m", "FDPE", "m"),
    ("fdoe_deg", "FDOE", "deg"),
    ("aer_deg", "AER", "deg"),
)
ODOM_TOPIC = "odom"
FILTERED_TOPIC = "odometry/filtered"
STATUS_TOPIC = "dock/status"
START_TOPIC = "dock/start"
GROUND_TRUTH_TOPIC = "/sim/ground_truth"
EPISODE_TOPIC = "/sim/episode"
#: Node inputs the check writes itself: one docking request, and a status asking for each plan.
SYNTHESISED_INPUTS = frozenset({START_TOPIC, STATUS_TOPIC})
#: Node inputs a recording may lack (the controller's output): the node then plans without them.
OPTIONAL_INPUTS = frozenset({FILTERED_TOPIC})
OVERLAY_FRAMES = 4


class CheckPlansError(ValueError):
    """Bad input: the message names the file, the topic or the argument and what is wrong."""


# --------------------------------------------------------------------------------------------
# Reading a recording
# --------------------------------------------------------------------------------------------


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


def input_topics(node: Any, namespace: str) -> dict[str, str]:
    """The policy node's inputs (name -> recorded ROS topic), those the check writes itself left out."""
    from bridge.transport import resolve_key

    return {
        i.name: normalize_topic(resolve_key(i.name, namespace))
        for i in node.inputs
        if i.name not in SYNTHESISED_INPUTS
    }


def check_inputs(scan: Scan, node: Any, namespace: str, policy: str) -> None:
    """CheckPlansError naming every input topic of the policy's node that the recording lacks."""
    lacking = []
    for inp in node.inputs:
        if inp.name in SYNTHESISED_INPUTS:
            continue
        topic = input_topics(node, namespace)[inp.name]
        have = scan.image_stamps.get(topic) if inp.msgtype == msgs.IMAGE else scan.small.get(topic)
        if have:
            continue
        if inp.name in OPTIONAL_INPUTS:
            log.warning("%s: no %s in the recording; policy %s plans without it", scan.path, topic, policy)
        else:
            lacking.append(topic)
    if not lacking:
        return
    what = ", ".join(lacking)
    if node.spec.reads_oracle:
        raise CheckPlansError(
            f"{scan.path}: policy {policy!r} plans from the privileged dock pose on {what}, which the "
            "recording does not hold (only simulation recordings have it; check a camera policy on a "
            "robot recording)"
        )
    raise CheckPlansError(f"{scan.path}: policy {policy!r} reads {what}, which the recording does not hold")


# --------------------------------------------------------------------------------------------
# The policy node, fed from the recording
# --------------------------------------------------------------------------------------------


def parse_policy_args(items: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings -> ``policy_args`` (each value read as a YAML scalar: numbers and
    booleans typed, anything else a string)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not key.isidentifier():
            raise CheckPlansError(f"--policy-arg {item!r}: expected KEY=VALUE (e.g. ckpt=runs/train/best)")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            value = text
        out[key] = text if isinstance(value, (dict, list)) or value is None else value
    return out


def contact_offset(simulation: bool) -> float:
    """``contact_offset_m`` the policy node is given: the run graph's in simulation, the robot's
    (the policy node's default, what ``launch_robot.yaml`` leaves it at) otherwise."""
    if simulation:
        from cosim.run.graph import contact_offset_m

        return contact_offset_m(None)  # robot and dock geometry; no scenario field changes it
    from policies.nodes import DEFAULT_CONTACT_OFFSET_M

    return DEFAULT_CONTACT_OFFSET_M


def build_policy_node(policy: str, policy_args: dict[str, Any], contact_offset_m: float) -> Any:
    """The registry's preflight, then :class:`policies.nodes.PolicyNode` as a run builds it."""
    from policies.nodes import PolicyNode
    from policies.registry import get_policy_spec

    try:
        spec = get_policy_spec(policy)
    except KeyError as err:
        raise CheckPlansError(str(err.args[0])) from None
    try:
        spec.check(policy_args)  # as cosim run does before any process starts: a learned policy's checkpoint
        return PolicyNode(policy=policy, contact_offset_m=contact_offset_m, policy_args=policy_args)
    except (ValueError, TypeError, OSError) as err:
        text = str(err)
        raise CheckPlansError(text if text.startswith("policy") else f"policy {policy!r}: {text}") from None


@dataclasses.dataclass
class PlanAttempt:
    """What the node did with one frame: the plan (None: none), why not, and what it lacked."""

    xy: np.ndarray | None = None
    yaw: np.ndarray | None = None
    stamp_s: float | None = None
    failure: str | None = None
    missing: list[str] = dataclasses.field(default_factory=list)


class NodeFeeder:
    """Runs the policy node on an in-memory bus and hands it the recording, frame by frame."""

    def __init__(self, node: Any, scan: Scan, namespace: str) -> None:
        from bridge.node import NodeRuntime
        from bridge.transport import LocalBus, resolve_key

        self.node = node
        self.scan = scan
        # The node steps whenever the check asks (on the live node's 25 Hz grid a frame closer
        # than 40 ms to the one before would not be planned).
        node.period_s = 0.0
        self.bus = LocalBus()
        self.runtime = NodeRuntime(node, self.bus.transport(), namespace=namespace, lockstep=False)
        self.inputs = {i.name: i for i in node.inputs}
        self.topics = input_topics(node, namespace)
        self._key = {name: resolve_key(name, namespace) for name in self.inputs}
        self._next: dict[str, int] = {}  # input -> index of its next recorded message to hand over
        self._plans: list[Any] = []
        self._events: list[dict[str, Any]] = []
        self.bus.subscribe(resolve_key("dock/plan", namespace), self._on_plan)
        self.bus.subscribe(resolve_key("dock/policy_event", namespace), self._on_event)
        self.requests = 0
        self._errors: set[str] = set()

    def _on_plan(self, key: str, payload: bytes, tag: int) -> None:
        self._plans.append(msgs.deserialize(payload, msgs.PATH))

    def _on_event(self, key: str, payload: bytes, tag: int) -> None:
        try:
            event = json.loads(msgs.deserialize(payload, msgs.STRING).data)
        except ValueError:
            return
        if isinstance(event, dict):
            self._events.append(event)

    def _put(self, name: str, payload: bytes) -> None:
        from bridge.transport import NO_TAG

        self.bus.deliver(self._key[name], payload, NO_TAG)

    def plan(self, stamp_ns: int, images: dict[str, bytes]) -> PlanAttempt:
        """The plan the node makes when asked at the colour frame ``stamp_ns``, given that frame's
        ``images`` (node input -> raw Image CDR) and every other input recorded up to its stamp."""
        now = stamp_ns / 1e9
        missing = []
        for name, inp in self.inputs.items():
            if name in SYNTHESISED_INPUTS:
                continue
            if inp.msgtype == msgs.IMAGE:
                if name in images:
                    self._put(name, images[name])
                else:
                    missing.append(name)
                continue
            items = self.scan.small.get(self.topics[name], [])
            i = self._next.get(name, 0)
            while i < len(items) and items[i][0] <= stamp_ns:
                self._put(name, items[i][1])
                i += 1
            self._next[name] = i
        if self.requests == 0 and START_TOPIC in self.inputs:
            start = msgs.make(msgs.DOCK_COMMAND, header=now, command="start", request_id=1)
            self._put(START_TOPIC, msgs.serialize(start, msgs.DOCK_COMMAND))
        self.requests += 1
        if STATUS_TOPIC in self.inputs:
            status = msgs.make(
                msgs.DOCK_STATUS,
                header=now,
                request_id=1,
                phase="waiting_for_plan",
                result_code="",
                message="",
                retries=0,
                plan_request=self.requests,
            )
            self._put(STATUS_TOPIC, msgs.serialize(status, msgs.DOCK_STATUS))
        self._plans.clear()
        self._events.clear()
        try:
            self.runtime.poll_realtime(now)
        except Exception as exc:  # a planner that raises on one frame fails that frame
            reason = f"{type(exc).__name__}: {exc}"
            if reason not in self._errors:
                self._errors.add(reason)
                log.warning("policy raised on the frame at %.3f s: %s", now, reason, exc_info=True)
            return PlanAttempt(failure=f"policy error: {reason}", missing=missing)
        if self._plans:
            plan = self._plans[-1]
            xy, yaw = msgs.path_to_arrays(plan)
            return PlanAttempt(xy, yaw, msgs.stamp_s(plan.header), missing=missing)
        failures = [e["failure"] for e in self._events if e.get("failure")]
        stale = [
            self.topics[n]
            for n in self.inputs
            if n not in SYNTHESISED_INPUTS and n not in OPTIONAL_INPUTS and self.runtime.latest(n) is None
        ]
        if failures:
            reason = f"policy: {failures[-1]}"
        elif stale:
            reason = "nothing fresh on " + ", ".join(stale) + " at the frame's time"
        else:
            reason = "the policy published no plan"
        return PlanAttempt(failure=reason, missing=missing)

    def close(self) -> None:
        self.runtime.shutdown()


def pair_images(scan: Scan, selected: list[int], node: Any, namespace: str) -> dict[int, dict[str, int]]:
    """For each selected colour stamp, the stamp of the message each image input gets with it.

    The colour frame itself, and for another image input (aligned depth) the recorded message
    nearest in time that the node would still take: not older than the input's ``staleness_s``,
    not further ahead than a realtime runtime accepts (``bridge.node.FUTURE_TOLERANCE_S``). In a
    simulation recording that is the image of the same stamp; a driver may stamp its aligned depth
    a little apart from the colour frame.
    """
    from bridge.node import FUTURE_TOLERANCE_S

    topics = input_topics(node, namespace)
    out: dict[int, dict[str, int]] = {s: {} for s in selected}
    for inp in node.inputs:
        if inp.msgtype != msgs.IMAGE:
            continue
        topic = topics[inp.name]
        if topic == scan.colour_topic:
            for s in selected:
                out[s][inp.name] = s
            continue
        stamps = np.array(sorted(scan.image_stamps.get(topic, ())), dtype=np.int64)
        if len(stamps) == 0:
            continue
        for s in selected:
            k = int(np.searchsorted(stamps, s))
            near = min(stamps[max(0, k - 1) : k + 1], key=lambda x: abs(int(x) - s))
            dt = (int(near) - s) / 1e9
            if -inp.staleness_s <= dt <= FUTURE_TOLERANCE_S:
                out[s][inp.name] = int(near)
    return out


def frames_with_images(
    scan: Scan, pairing: dict[int, dict[str, int]], image_inputs: dict[str, str]
) -> Iterator[tuple[int, dict[str, bytes]]]:
    """``(stamp_ns, {input: raw Image CDR})`` for each selected colour stamp (``pairing``'s keys),
    in stamp order.

    ``image_inputs``: the node's image inputs (name -> ROS topic); ``pairing``: what
    :func:`pair_images` chose. The second pass over the file: only the chosen images are
    decompressed (``runtime.replay.live_form``: what the live topic carried, depth bit for bit), and a
    frame is handed on as soon as its images have been read, so the memory held is a frame or two
    whatever the file's size.
    """
    from bridge.image_transport import COMPRESSED_IMAGE, split_transport_topic
    from runtime.replay import live_form

    selected = sorted(pairing)
    if not image_inputs:
        for stamp in selected:
            yield stamp, {}
        return
    users: dict[tuple[str, int], list[int]] = defaultdict(list)  # (input, image stamp) -> frames
    for frame, chosen in pairing.items():
        for name, stamp in chosen.items():
            users[(name, stamp)].append(frame)
    needs = {frame: set(chosen) for frame, chosen in pairing.items()}
    by_topic = {t: n for n, t in image_inputs.items()}
    topics = set().union(*(_image_topics(t) for t in image_inputs.values()))
    got: dict[int, dict[str, bytes]] = defaultdict(dict)
    done: set[tuple[str, int]] = set()
    order = iter(selected)
    nxt = next(order, None)
    for msg in read_recording(scan.path, topics):
        split = split_transport_topic(msg.topic) if msg.msgtype == COMPRESSED_IMAGE else None
        name = by_topic.get(msg.topic if split is None else split[0])
        if name is None:
            continue
        try:
            stamp = _stamp_ns(msgs.deserialize(msg.data, msg.msgtype).header)
        except (msgs.MessageError, KeyError):
            continue  # counted in the first pass
        key = (name, stamp)
        if key not in users or key in done:
            continue
        done.add(key)
        live = live_form(msg)
        for frame in users[key]:
            if live is None:  # an image that does not decode (logged): the frame goes without it
                needs[frame].discard(name)
            else:
                got[frame][name] = live[1]
        while nxt is not None and needs[nxt] <= set(got.get(nxt, {})):
            yield nxt, got.pop(nxt, {})
            nxt = next(order, None)
    while nxt is not None:  # frames whose images were unreadable
        yield nxt, got.pop(nxt, {})
        nxt = next(order, None)


# --------------------------------------------------------------------------------------------
# Comparing
# --------------------------------------------------------------------------------------------


def compare_paths(
    plan_xy: np.ndarray, plan_yaw: np.ndarray, ref_xy: np.ndarray, ref_yaw: np.ndarray
) -> dict[str, float]:
    """The errors of one resampled plan against one resampled reference (same length)."""
    from learning.metrics import sample_metrics

    m = sample_metrics(plan_xy, plan_yaw, ref_xy, ref_yaw)
    dist = np.linalg.norm(np.asarray(plan_xy, np.float64) - np.asarray(ref_xy, np.float64), axis=1)
    return {
        "l2_m": m["l2_m"],
        "max_m": float(dist.max()),
        "fdpe_m": m["fdpe_m"],
        "fdoe_deg": m["fdoe_deg"],
        "aer_deg": m["aer_deg"],
        "final_ok": m["final_ok"],
    }


def resampled(poses_xy: np.ndarray, poses_yaw: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
    """A path (first pose its start) as ``q`` poses, the way dataset labels are made."""
    from learning.data import resample_path

    xy, yaw = resample_path(np.asarray(poses_xy, np.float64), np.asarray(poses_yaw, np.float64), q)
    return xy.astype(np.float64), yaw.astype(np.float64)


def expert_plan(
    robot_world: tuple[float, float, float], dock_world: tuple[float, float, float], contact_offset_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The reference expert's plan (the ``expert`` policy's default configuration) from true poses,
    in the robot frame."""
    from policies.expert.vpg import plan_vpg
    from policies.registry import get_policy_spec

    cfg = get_policy_spec("expert").config({}, contact_offset_m=contact_offset_m)
    return plan_vpg(robot_world, dock_world, cfg.contact_offset_m, cfg.vpg_params())


@dataclasses.dataclass
class FrameResult:
    """One checked frame: the report's row and, for plots, the resampled paths."""

    row: dict[str, Any]
    paths: dict[str, tuple[np.ndarray, np.ndarray]] = dataclasses.field(default_factory=dict)


def compare_frame(scan: Scan, attempt: PlanAttempt, contact_offset_m: float) -> tuple[dict, dict]:
    """``(errors per reference, resampled paths)`` of a plan; a reference that cannot be formed is
    None (no ground truth, or the plan's stamp outside it)."""
    q = len(attempt.xy) - 1
    plan_xy, plan_yaw = resampled(attempt.xy, attempt.yaw, q)
    paths = {"plan": (plan_xy, plan_yaw)}
    errors: dict[str, dict | None] = {}
    s = attempt.stamp_s
    tracks = {"odom": scan.odom, "filtered": scan.filtered, "ground_truth": scan.ground_truth}
    for ref, track in tracks.items():
        driven = None if track is None else track.path_after(s)
        if driven is None:
            errors[ref] = None
            continue
        paths[ref] = resampled(driven[:, :2], driven[:, 2], q)
        errors[ref] = compare_paths(plan_xy, plan_yaw, *paths[ref])
    robot = None if scan.ground_truth is None else scan.ground_truth.pose_at(s)
    if robot is None or scan.dock_world is None:
        errors["expert"] = None
    else:
        xy, yaw = expert_plan(robot, scan.dock_world, contact_offset_m)
        paths["expert"] = resampled(xy, yaw, q)
        errors["expert"] = compare_paths(plan_xy, plan_yaw, *paths["expert"])
    return errors, paths


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(v)), "mean": float(v.mean()), "max": float(v.max())}


def reference_stats(rows: list[dict[str, Any]], ref: str) -> dict[str, Any] | None:
    """Median / mean / max of every error over the planned rows that have ``ref``."""
    have = [r[ref] for r in rows if r["status"] == "planned" and r.get(ref) is not None]
    if not have:
        return None
    out: dict[str, Any] = {"frames": len(have)}
    for key, _, _ in METRICS:
        out[key] = _stats([h[key] for h in have])
    out["final_ok_pct"] = 100.0 * float(np.mean([h["final_ok"] for h in have]))
    return out


def summarise(rows: list[dict[str, Any]], frames_in_recording: int) -> dict[str, Any]:
    """Counts, failure and skip reasons, error statistics per reference and per docking phase."""
    status = Counter(r["status"] for r in rows)
    phases = list(dict.fromkeys(r["phase"] for r in rows if r["status"] == "planned" and r["phase"]))
    by_phase = {}
    for phase in phases:
        sub = [r for r in rows if r["phase"] == phase]
        by_phase[str(phase)] = {
            "frames": sum(r["status"] == "planned" for r in sub),
            **{
                ref: {k: v["median"] for k, v in st.items() if isinstance(v, dict)}
                if (st := reference_stats(sub, ref)) is not None
                else None
                for ref in REFERENCES
            },
        }
    return {
        "frames_in_recording": frames_in_recording,
        "frames_selected": len(rows),
        "planned": status["planned"],
        "failed": status["failed"],
        "skipped": status["skipped"],
        "failures": dict(Counter(r["reason"] for r in rows if r["status"] == "failed").most_common()),
        "skips": dict(Counter(r["reason"] for r in rows if r["status"] == "skipped").most_common()),
        "errors": {ref: reference_stats(rows, ref) for ref in REFERENCES},
        "by_phase": by_phase,
    }


# --------------------------------------------------------------------------------------------
# The check
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class CheckResult:
    """The report (``report``: what ``check_plans.json`` holds) and the frames' paths."""

    report: dict[str, Any]
    frames: list[FrameResult]


def check_plans(
    recording: str | Path,
    policy: str,
    policy_args: dict[str, Any] | None = None,
    *,
    every: int = 1,
    namespace: str = "scout",
    progress: bool = False,
) -> CheckResult:
    """Run ``policy`` on every ``every``-th colour frame of ``recording`` and compare its plans
    (see the module docstring); :class:`CheckPlansError` on bad input."""
    from bridge.transport import resolve_key
    from policies.registry import get_policy_spec

    path = Path(recording)
    policy_args = dict(policy_args or {})
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise CheckPlansError(f"--every: expected a whole number >= 1, got {every!r}")
    try:
        get_policy_spec(policy)
    except KeyError as err:
        raise CheckPlansError(str(err.args[0])) from None

    log.info("check-plans: reading %s", path)
    scan = scan_recording(path, namespace)
    offset = contact_offset(scan.simulation)
    node = build_policy_node(policy, policy_args, offset)
    check_inputs(scan, node, namespace, policy)
    odom_topic = normalize_topic(resolve_key(ODOM_TOPIC, namespace))

    pending = _select_frames(scan, every, odom_topic)
    selected = [stamp for _, stamp, skip in pending if skip is None]
    log.info(
        "check-plans: %d colour frames, every %d: %d to plan with %s, %d skipped (after the robot's "
        "last motion or before odometry)",
        len(scan.colour_stamps),
        every,
        len(selected),
        policy,
        len(pending) - len(selected),
    )
    if not selected:
        raise CheckPlansError(
            f"{path}: no colour frame to check: none lies between the first message on {odom_topic} "
            "and the robot's last motion"
        )
    results = _plan_frames(scan, node, namespace, selected, offset, progress)
    frames = []
    for k, stamp, skip in pending:
        fr = FrameResult(_row(scan, stamp, "skipped", skip)) if skip is not None else results[stamp]
        fr.row["frame"] = k
        frames.append(fr)
    report = {
        "recording": str(path),
        "policy": policy,
        "policy_args": policy_args,
        "namespace": namespace,
        "every": every,
        "simulation": scan.simulation,
        "contact_offset_m": offset,
        **_references(scan, namespace, odom_topic),
        "summary": summarise([f.row for f in frames], len(scan.colour_stamps)),
        "frames": [f.row for f in frames],
    }
    s = report["summary"]
    log.info("check-plans: %d planned, %d failed, %d skipped", s["planned"], s["failed"], s["skipped"])
    return CheckResult(report, frames)


def _select_frames(scan: Scan, every: int, odom_topic: str) -> list[tuple[int, int, str | None]]:
    """(frame index, stamp ns, why not planned or None) of every ``every``-th colour frame."""
    t_end = scan.odom.motion_end()
    t_first = float(scan.odom.t[0])
    colour = scan.colour_stamps
    pending: list[tuple[int, int, str | None]] = []
    for k in range(0, len(colour), every):
        t = colour[k] / 1e9
        skip = None
        if t < t_first - 1e-9:
            skip = f"before the first message on {odom_topic}"
        elif t >= t_end - 1e-9:
            skip = "the robot did not move after this frame"
        pending.append((k, colour[k], skip))
    return pending


def _plan_frames(
    scan: Scan, node: Any, namespace: str, selected: list[int], offset: float, progress: bool
) -> dict[int, FrameResult]:
    """Feed the node each selected frame (with its paired images) and score its plan."""
    topics = input_topics(node, namespace)
    image_inputs = {i.name: topics[i.name] for i in node.inputs if i.msgtype == msgs.IMAGE}
    pairing = pair_images(scan, selected, node, namespace)
    feeder = NodeFeeder(node, scan, namespace)
    results: dict[int, FrameResult] = {}
    bar = _progress_bar(len(selected), progress)
    try:
        for stamp, images in frames_with_images(scan, pairing, image_inputs):
            fr = _frame_result(scan, stamp, feeder.plan(stamp, images), offset)
            fr.row["image_offsets_s"] = {
                n: (t - stamp) / 1e9 for n, t in pairing[stamp].items() if t != stamp
            }
            results[stamp] = fr
            bar.update(1)
            if not progress and (
                len(results) % max(1, len(selected) // 10) == 0 or len(results) == len(selected)
            ):
                log.info("check-plans: %d / %d frames done", len(results), len(selected))
    finally:
        bar.close()
        feeder.close()
    return results


def _references(scan: Scan, namespace: str, odom_topic: str) -> dict[str, Any]:
    """The report's ``references`` (topic of each) and ``missing`` (why a reference is absent)."""
    from bridge.transport import resolve_key

    truth = scan.ground_truth is not None
    filtered_topic = normalize_topic(resolve_key(FILTERED_TOPIC, namespace))
    missing = {}
    if scan.filtered is None:
        missing["filtered"] = (
            f"no {filtered_topic} in the recording (the controller's EKF did not run or was not recorded)"
        )
    if not truth:
        missing["ground_truth"] = (
            f"no {GROUND_TRUTH_TOPIC} in the recording (a robot recording has none): the driven path "
            "comes from wheel odometry alone"
        )
        missing["expert"] = (
            "the expert's plan needs the true robot and dock poses, which only a simulation recording holds"
        )
    references = {
        "odom": odom_topic,
        "filtered": filtered_topic if scan.filtered else None,
        "ground_truth": GROUND_TRUTH_TOPIC if truth else None,
        "expert": f"VPG from the true robot and dock poses of {GROUND_TRUTH_TOPIC}" if truth else None,
    }
    return {"references": references, "missing": missing}


def _row(scan: Scan, stamp: int, status: str, reason: str | None) -> dict[str, Any]:
    t = stamp / 1e9
    return {
        "frame": None,
        "stamp_s": t,
        "t_s": t - scan.t0,
        "phase": scan.phase_at(t),
        "status": status,
        "reason": reason,
    }


def _frame_result(scan: Scan, stamp: int, attempt: PlanAttempt, offset: float) -> FrameResult:
    if attempt.xy is None or len(attempt.xy) < 2:
        reason = attempt.failure or "the plan has a single pose"
        row = _row(scan, stamp, "failed", reason)
        row["missing_inputs"] = attempt.missing
        return FrameResult(row)
    if scan.odom.pose_at(attempt.stamp_s) is None:
        row = _row(scan, stamp, "failed", "the plan's stamp lies outside the recorded odometry")
        row["plan_stamp_s"] = attempt.stamp_s
        return FrameResult(row)
    from learning.metrics import plausibility_violation

    errors, paths = compare_frame(scan, attempt, offset)
    plan_xy, plan_yaw = paths["plan"]
    why = plausibility_violation(plan_xy, plan_yaw)
    row = _row(scan, stamp, "planned", None)
    row.update(
        plan_stamp_s=attempt.stamp_s,
        plan_poses=len(attempt.xy),
        points=len(plan_xy),
        plan_plausible=why is None,
        implausible_reason=why,
        missing_inputs=attempt.missing,
        **errors,
    )
    return FrameResult(row, paths)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="check-plans", file=sys.stderr, dynamic_ncols=True)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_arguments(parser: Any) -> None:
    """The options of ``cosim check-plans``."""
    parser.add_argument(
        "recording", metavar="RECORDING.mcap", help="the recording (cosim run or cosim robot record)"
    )
    parser.add_argument(
        "--policy", required=True, help="registered policy to plan with (expert | marker | dvdp | ...)"
    )
    parser.add_argument(
        "--policy-arg",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="one of the policy's arguments (its policy_args), e.g. ckpt=runs/train/best.safetensors; "
        "repeatable; VALUE is read as a YAML scalar",
    )
    parser.add_argument(
        "--every", type=int, default=1, metavar="N", help="plan on every N-th colour frame (default 1: all)"
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        help="output folder for check_plans.json, check_plans.md and plots/ "
        "(default: a new runs/check-plans-NAME-YYYYmmdd-HHMMSS-xxxxxx)",
    )
    parser.add_argument(
        "--namespace", default="scout", help="robot namespace of the recording's topics (default scout)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar over the frames")


def command(args: Any) -> int:
    """``cosim check-plans``: exit 0 with the report written, 2 on bad input."""
    from cosim.check_plans_report import write_report
    from cosim.run.progress import progress_wanted

    try:
        policy_args = parse_policy_args(args.policy_arg)
        result = check_plans(
            args.recording,
            args.policy,
            policy_args,
            every=args.every,
            namespace=args.namespace,
            progress=not args.no_progress and progress_wanted(sys.stderr, False),
        )
    except CheckPlansError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
    else:
        from cosim.run.command import new_run_dir

        out = new_run_dir(Path("runs"), f"check-plans-{Path(args.recording).stem}")
    write_report(result, out)
    s = result.report["summary"]
    print(f"{s['planned']} plans checked, {s['failed']} failed, {s['skipped']} skipped: {out / OUT_MD}")
    return 0
