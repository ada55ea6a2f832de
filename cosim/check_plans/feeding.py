"""The policy node of ``cosim check-plans``, fed from the recording.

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
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections import defaultdict
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from bridge import messages as msgs
from bridge.record import normalize_topic
from cosim.check_plans.recording import (
    FILTERED_TOPIC,
    STATUS_TOPIC,
    CheckPlansError,
    Scan,
    _image_topics,
    _stamp_ns,
    read_recording,
)

log = logging.getLogger(__name__)

START_TOPIC = "dock/start"
#: Node inputs the check writes itself: one docking request, and a status asking for each plan.
SYNTHESISED_INPUTS = frozenset({START_TOPIC, STATUS_TOPIC})
#: Node inputs a recording may lack (the controller's output): the node then plans without them.
OPTIONAL_INPUTS = frozenset({FILTERED_TOPIC})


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
    live_skip: str | None = None
    """Why the live node would not have planned from this frame (None: it would)."""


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
            planner = getattr(self.node, "planner", None)
            live = planner.live_skip(self.runtime.io) if planner is not None else None
            return PlanAttempt(xy, yaw, msgs.stamp_s(plan.header), missing=missing, live_skip=live)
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
