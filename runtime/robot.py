"""``cosim robot``: the real-robot side of the harness (preflight, up, dock, record).

* ``preflight``: before anything moves, listens for ``--timeout`` seconds and checks every topic the
  robot stack needs (present, rate, encoding, size, frame id), the offset between sensor stamps
  and this host's clock, the base's CAN state and control mode (from ``base/state``), and prints
  the camera extrinsic in use. One OK/FAIL row each with the reason; exit 0 all OK, 1 any FAIL,
  2 bad input.
* ``up``: starts the launch description (base node, controller, policy) in realtime mode, supervised
  as in simulation (:class:`runtime.launcher.Launcher`: deaths and hangs reported); Ctrl-C stops the
  base first (its exit path sends zero), then the rest. ``--fake-base`` puts the base node on a
  virtual bus with the simulated SCOUT firmware (a bench without a robot), ``--can-log`` logs
  every CAN frame.
* ``dock``: sends the docking request and follows ``dock/status`` to a typed result: ``docked``
  (exit 0) or ``failed:<code>`` (exit 1), including ``controller_lost`` when the controller's
  status stops for ``--silence-s`` or the base reports a stale ``cmd_vel``; Ctrl-C and its own
  ``--timeout`` cancel the request (the controller then commands zero).
* ``record``: one MCAP of every known topic (base state and raw CAN frames included) until Ctrl-C
  or ``--duration``.

All of them join the Zenoh router of the robot (zenoh-bridge-ros2dds, ``--connect``); none opens a
port of its own except ``up`` without ``--connect`` (it then hosts the router, as ``cosim run``).
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bridge import messages as msgs
from bridge.transport import open_client, resolve_key, zenoh_config

log = logging.getLogger(__name__)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"  # zenoh-bridge-ros2dds's default listener
CLOCK_OFFSET_MAX_S = 0.1  # the controller's staleness limits are 0.3-0.5 s (docs/hardware.md)


@dataclass(frozen=True)
class TopicCheck:
    """What preflight expects of one topic."""

    name: str  # relative to the namespace
    msgtype: str
    min_rate_hz: float
    encoding: str | None = None
    frame_id: str | None = None
    stamped: bool = True


ROBOT_TOPICS: tuple[TopicCheck, ...] = (
    TopicCheck("camera/color/image_raw", msgs.IMAGE, 5.0, "rgb8", "camera_color_optical_frame"),
    TopicCheck("camera/color/camera_info", msgs.CAMERA_INFO, 1.0, None, "camera_color_optical_frame"),
    TopicCheck(
        "camera/aligned_depth_to_color/image_raw", msgs.IMAGE, 5.0, "16UC1", "camera_color_optical_frame"
    ),
    TopicCheck("livox/lidar", msgs.POINTCLOUD2, 5.0, None, "livox_frame"),
    TopicCheck("livox/imu", msgs.IMU, 50.0, None, "livox_frame"),
    TopicCheck("odom", msgs.ODOMETRY, 20.0, None, None),
    TopicCheck("base/state", msgs.STRING, 1.0, stamped=False),
)


@dataclass
class _Seen:
    wall: list[float] = field(default_factory=list)
    offsets: list[float] = field(default_factory=list)  # host time - stamp at arrival
    last: Any = None
    rejected: str | None = None


@dataclass(frozen=True)
class Row:
    check: str
    ok: bool
    reason: str


#: The camera topics a D455 driver publishes, as ROS names the policy node reads remapped to:
#: ``scout`` is realsense-ros started with camera_namespace:=scout camera_name:=camera (the launch
#: file's default, no remap); ``realsense-default`` its defaults (no camera_namespace argument).
CAMERA_TOPICS: dict[str, dict[str, str]] = {
    "scout": {},
    "realsense-default": {
        "camera/color/image_raw": "/camera/camera/color/image_raw",
        "camera/color/camera_info": "/camera/camera/color/camera_info",
        "camera/aligned_depth_to_color/image_raw": "/camera/camera/aligned_depth_to_color/image_raw",
        "camera/aligned_depth_to_color/camera_info": "/camera/camera/aligned_depth_to_color/camera_info",
    },
}


def apply_camera_topics(specs, profile: str) -> None:
    """Remap the policy node's camera inputs to the topic names of a driver setup (CAMERA_TOPICS)."""
    from runtime.launcher import LaunchError

    if profile not in CAMERA_TOPICS:
        raise LaunchError(f"--camera-topics: {profile!r} is not one of {', '.join(CAMERA_TOPICS)}")
    if CAMERA_TOPICS[profile]:
        node = policy_node(specs)
        node.remap = {**node.remap, **CAMERA_TOPICS[profile]}


def wire_names(specs) -> dict[str, str]:
    """Each topic a launch's nodes remap -> the name it has on the wire (what preflight checks)."""
    out: dict[str, str] = {}
    for spec in specs:
        for name, target in spec.remap.items():
            out.setdefault(name, target)
    return out


def _label(name: str, namespace: str) -> str:
    return name if name.startswith("/") else f"/{namespace}/{name}"


def robot_checks(specs) -> tuple[TopicCheck, ...]:
    """:data:`ROBOT_TOPICS` as this launch description's nodes read them: the LiDAR as
    livox_ros_driver2's CustomMsg when the controller's ``lidar_format`` is ``livox_custom``."""
    import dataclasses

    ctrl = next((s for s in specs if s.name == "controller"), None)
    custom = ctrl is not None and ctrl.params.get("lidar_format") == "livox_custom"
    return tuple(
        dataclasses.replace(c, msgtype=msgs.LIVOX_CUSTOM_MSG) if custom and c.name == "livox/lidar" else c
        for c in ROBOT_TOPICS
    )


def _collect(
    session,
    namespace: str,
    prefix: str,
    timeout_s: float,
    wire: dict[str, str] | None = None,
    checks: tuple[TopicCheck, ...] = ROBOT_TOPICS,
) -> dict[str, _Seen]:
    wire = wire or {}
    seen: dict[str, _Seen] = defaultdict(_Seen)
    lock = threading.Lock()
    subs = []
    for check in checks:

        def on_sample(sample, check=check) -> None:
            now = time.time()
            entry = seen[check.name]
            try:
                msg = msgs.decode(sample.payload.to_bytes(), check.msgtype)
            except msgs.MessageError as err:
                with lock:
                    entry.rejected = err.reason
                return
            with lock:
                entry.wall.append(now)
                entry.last = msg
                if check.stamped:
                    entry.offsets.append(now - msgs.stamp_s(msg.header))

        key = resolve_key(wire.get(check.name, check.name), namespace, prefix)
        subs.append(session.declare_subscriber(key, on_sample))
    time.sleep(timeout_s)
    for s in subs:
        s.undeclare()
    with lock:
        return {k: v for k, v in seen.items()}


def _topic_rows(
    seen: dict[str, _Seen],
    timeout_s: float,
    namespace: str,
    wire: dict[str, str] | None = None,
    checks: tuple[TopicCheck, ...] = ROBOT_TOPICS,
) -> list[Row]:
    wire = wire or {}
    rows = []
    for c in checks:
        topic = _label(wire.get(c.name, c.name), namespace)
        e = seen.get(c.name)
        if e is None or not e.wall:
            why = (
                f"rejected: {e.rejected}"
                if e is not None and e.rejected
                else f"no message within {timeout_s:g} s"
            )
            rows.append(Row(topic, False, f"missing ({why})"))
            continue
        span = e.wall[-1] - e.wall[0]
        rate = (len(e.wall) - 1) / span if span > 0 else 0.0
        problems = []
        if rate < c.min_rate_hz:
            problems.append(f"rate {rate:.1f} Hz < {c.min_rate_hz:g} Hz")
        if c.encoding is not None and e.last.encoding != c.encoding:
            problems.append(f"encoding {e.last.encoding!r}, expected {c.encoding!r}")
        if c.frame_id is not None and e.last.header.frame_id != c.frame_id:
            problems.append(f"frame_id {e.last.header.frame_id!r}, expected {c.frame_id!r}")
        detail = f"{rate:.1f} Hz"
        if c.msgtype == msgs.IMAGE:
            detail += f", {e.last.width}x{e.last.height} {e.last.encoding}"
        rows.append(Row(topic, not problems, "; ".join(problems) or detail))
    # Size: depth aligned to colour, and both the size camera_info describes.
    color, depth, info = (
        seen.get(n)
        for n in (
            "camera/color/image_raw",
            "camera/aligned_depth_to_color/image_raw",
            "camera/color/camera_info",
        )
    )
    if all(x is not None and x.last is not None for x in (color, depth, info)):
        sizes = {(x.last.width, x.last.height) for x in (color, depth, info)}
        rows.append(
            Row(
                "camera sizes",
                len(sizes) == 1,
                f"colour, aligned depth and camera_info agree: {sizes.pop()}"
                if len(sizes) == 1
                else f"colour/depth/camera_info sizes differ: {sorted(sizes)}",
            )
        )
    return rows


def _clock_rows(seen: dict[str, _Seen]) -> list[Row]:
    rows = []
    for c in ROBOT_TOPICS:
        e = seen.get(c.name)
        if not c.stamped or e is None or not e.offsets:
            continue
        # The smallest latency-inclusive offset is the closest to the true clock offset.
        offset = min(e.offsets, key=abs) if min(e.offsets) < 0 else min(e.offsets)
        ok = abs(offset) <= CLOCK_OFFSET_MAX_S
        where = "ahead of" if offset < 0 else "behind"
        rows.append(
            Row(
                f"clock /{c.name}",
                ok,
                f"stamps {abs(offset) * 1e3:.0f} ms {where} this host "
                f"(limit {CLOCK_OFFSET_MAX_S * 1e3:.0f} ms)"
                + ("" if ok else "; PTP/chrony not synchronised?"),
            )
        )
    return rows


G = 9.80665


def _imu_rows(seen: dict[str, _Seen]) -> list[Row]:
    """The IMU's acceleration unit, from its magnitude at rest: livox_ros_driver2 reports the
    MID-360's in g, sensor_msgs/Imu asks for m/s^2. Nothing in the stack reads it (the EKF fuses the
    gyro), but a recording or another consumer must know which; anything else is a fault."""
    e = seen.get("livox/imu")
    if e is None or e.last is None:
        return []
    a = e.last.linear_acceleration
    norm = math.sqrt(a.x * a.x + a.y * a.y + a.z * a.z)
    what = "IMU acceleration unit"
    if abs(norm - G) <= 0.15 * G:
        return [Row(what, True, f"|a| {norm:.2f}: m/s^2 (sensor_msgs/Imu's unit)")]
    if abs(norm - 1.0) <= 0.15:
        return [Row(what, True, f"|a| {norm:.3f}: g (livox_ros_driver2's; x {G} for m/s^2)")]
    return [Row(what, False, f"|a| {norm:.2f} is neither 1 g nor {G} m/s^2: moving, or faulty?")]


def _base_rows(seen: dict[str, _Seen]) -> list[Row]:
    e = seen.get("base/state")
    if e is None or e.last is None:
        return [Row("CAN state", False, "no base/state: is the base node running (cosim robot up)?")]
    try:
        st = json.loads(e.last.data)
    except ValueError:
        return [Row("CAN state", False, f"base/state is not JSON: {e.last.data[:60]!r}")]
    rows = []
    vs, mode = st.get("vehicle_state"), st.get("control_mode")
    if vs is None:
        rows.append(
            Row("CAN state", False, "no feedback from the base over CAN yet (base on? bitrate? wiring?)")
        )
    else:
        ok = vs == 0 and not st.get("estop") and st.get("send_errors", 0) == 0
        rows.append(
            Row(
                "CAN state",
                ok,
                f"vehicle state {vs} (0 normal), software e-stop {'latched' if st.get('estop') else 'off'}, "
                f"{st.get('send_errors', 0)} send errors, {st.get('decode_errors', 0)} bad frames, "
                f"battery {st.get('battery_v')} V",
            )
        )
        rows.append(
            Row(
                "control mode",
                mode == 1,
                "CAN (1)" if mode == 1 else f"{mode}, not CAN (1): transmitter SWB in command position?",
            )
        )
    return rows


def _extrinsic_row(launch_specs) -> Row:
    from robots.scout_mini import PARAMS_PATH, T_base_camera

    policy = next((s for s in launch_specs if s.name == "policy"), None)
    given = None if policy is None else policy.params.get("T_base_camera")
    T = given or T_base_camera()
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -T[2][2]))))
    source = "the launch file (overrides params.yaml)" if given else f"{PARAMS_PATH.name}"
    return Row(
        "camera extrinsic",
        True,
        f"T_base_camera from {source}: xyz ({T[0][3]:.3f}, {T[1][3]:.3f}, {T[2][3]:.3f}) m, "
        f"pitch {pitch:.1f} deg",
    )


def preflight(
    launch: str | Path,
    timeout_s: float,
    connect: list[str],
    namespace: str = "scout",
    prefix: str = "",
    camera_topics: str = "scout",
) -> tuple[list[Row], int]:
    """The checks' rows and the exit status (0 all OK, 1 any FAIL). Raises ``LaunchError``/``OSError``.

    Each topic is checked under the name the launch description's remaps give it (and
    ``camera_topics``, :data:`CAMERA_TOPICS`): what the nodes will read."""
    import zenoh

    from runtime.launcher import load_launch

    specs = load_launch(launch)
    apply_camera_topics(specs, camera_topics)
    wire = wire_names(specs)
    checks = robot_checks(specs)
    try:
        session = zenoh.open(zenoh_config(mode="client", connect=connect))
    except Exception as err:  # zenoh.ZError: nothing listens there
        rows = [
            Row(
                "zenoh router",
                False,
                f"cannot reach {', '.join(connect)}: is zenoh-bridge-ros2dds up? ({err})",
            )
        ]
        return rows + _topic_rows({}, 0.0, namespace, wire, checks) + [_extrinsic_row(specs)], 1
    try:
        seen = _collect(session, namespace, prefix, timeout_s, wire, checks)
    finally:
        session.close()
    rows = (
        _topic_rows(seen, timeout_s, namespace, wire, checks)
        + _clock_rows(seen)
        + _imu_rows(seen)
        + _base_rows(seen)
        + [_extrinsic_row(specs)]
    )
    return rows, 0 if all(r.ok for r in rows) else 1


def latest_messages(
    connect: list[str],
    topics: dict[str, str],
    timeout_s: float,
    namespace: str = "scout",
    prefix: str = "",
    wire: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The newest decoded message of each topic (name -> ROS type), once all arrived or after
    ``timeout_s``; topics under the names ``wire`` (the launch's remaps) gives them."""
    wire = wire or {}
    session = open_client(connect, "robot calibrate")
    got: dict[str, Any] = {}
    lock = threading.Condition()

    def keep(name: str, msgtype: str):
        def on_sample(sample) -> None:
            try:
                msg = msgs.decode(sample.payload.to_bytes(), msgtype)
            except msgs.MessageError:
                return
            with lock:
                got[name] = msg
                lock.notify_all()

        return on_sample

    subs = [
        session.declare_subscriber(resolve_key(wire.get(n, n), namespace, prefix), keep(n, t))
        for n, t in topics.items()
    ]
    try:
        with lock:
            lock.wait_for(lambda: len(got) == len(topics), timeout=timeout_s)
            return dict(got)
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()


def print_rows(rows: list[Row], out=None) -> None:
    out = out or sys.stdout  # looked up at call time (a redirected stdout)
    width = max(len(r.check) for r in rows)
    for r in rows:
        print(f"{'OK  ' if r.ok else 'FAIL'}  {r.check:<{width}}  {r.reason}", file=out)


# --- up ---------------------------------------------------------------------------------------


BASE_NODE = "bridge.hardware.scout_can:ScoutBaseNode"


def bench_base(specs, fake_base: bool = False, can_log: str | Path | None = None) -> None:
    """Point the launch description's base node at a bench instead of the robot, in place.

    ``fake_base``: the base node's bus becomes a python-can ``virtual`` bus with the simulated SCOUT
    firmware on it in the same process (``ScoutBaseNode(fake_firmware=True)``); nothing else in the
    description changes. ``can_log``: every frame on the base's bus goes to that python-can log
    file (``frame_log``; ``.log`` = candump ``-l`` format), on the robot's CAN as well.
    Raises ``LaunchError`` when the description has no ``ScoutBaseNode``.
    """
    from runtime.launcher import LaunchError

    if not fake_base and can_log is None:
        return
    base = next((s for s in specs if s.node == BASE_NODE), None)
    if base is None:
        raise LaunchError(f"--fake-base/--can-log need a {BASE_NODE} node in the launch description")
    if fake_base:
        base.params = {**base.params, "interface": "virtual", "fake_firmware": True}
        base.params.pop("bitrate", None)
    if can_log is not None:
        base.params = {**base.params, "frame_log": str(Path(can_log).resolve())}


def policy_node(specs):
    """The launch description's ``policy`` node (LaunchError when it has none)."""
    from runtime.launcher import LaunchError

    node = next((s for s in specs if s.name == "policy"), None)
    if node is None:
        raise LaunchError("no node named 'policy'")
    return node


def up(
    launch: str | Path,
    connect: list[str],
    namespace: str = "scout",
    ready: threading.Event | None = None,
    fake_base: bool = False,
    can_log: str | Path | None = None,
    policy_params: dict | None = None,
    services: Callable[[str], Callable[[], None]] | None = None,
    camera_topics: str = "scout",
) -> int:
    """Run the launch description until Ctrl-C/SIGTERM, the base stopped first; 0, or 1 after failures.

    ``fake_base``/``can_log``: see :func:`bench_base`. ``policy_params``: the policy node's
    parameters in place of the launch file's (``cosim robot up --policy/--ckpt``, checked by
    :func:`policies.on_robot.robot_policy_params` before this is called). ``services``: started
    with the router's endpoint once the stack is up (the DockRobot action server, ``cosim robot
    up``), returns what stops them.
    """
    from runtime.launcher import Launcher, load_launch

    specs = load_launch(launch)
    bench_base(specs, fake_base, can_log)
    apply_camera_topics(specs, camera_topics)
    if policy_params is not None:
        policy_node(specs).params = dict(policy_params)
    print(f"policy: {policy_node(specs).params.get('policy')}", flush=True)
    if fake_base:
        print(
            "bench: the base node talks to a simulated SCOUT firmware (--fake-base), not a robot", flush=True
        )
    router = connect[0] if connect else None

    def on_failure(f) -> None:
        print(f"FAIL  {f.code()}: {f.detail}", file=sys.stderr, flush=True)

    launcher = Launcher(specs, mode="realtime", namespace=namespace, router=router, on_failure=on_failure)
    try:
        with launcher:
            launcher.wait_alive(timeout_s=60)
            print(
                f"robot stack up: {', '.join(s.name for s in specs)} (Ctrl-C stops the base first)",
                flush=True,
            )
            # Where the other robot commands join: our own router (a free loopback port) or --connect.
            how = "its own router" if router is None else "the router"
            print(f"zenoh: {how} at {launcher.endpoint} (cosim robot dock --connect {launcher.endpoint})")
            stop_services = services(launcher.endpoint) if services is not None else None
            if ready is not None:
                ready.set()
            try:
                while True:
                    time.sleep(0.2)
            except (KeyboardInterrupt, SystemExit):
                pass
            finally:
                if stop_services is not None:
                    stop_services()
                if "base" in launcher.procs:
                    # The base first: its stop() sends a zero frame before the controller can vanish.
                    launcher.stop_node("base", timeout_s=2.0)
    except KeyboardInterrupt:
        pass
    return 1 if launcher.failures else 0


# --- dock -------------------------------------------------------------------------------------


def _action_calls(session: Any, action: str, namespace: str, prefix: str, goal_id: bytes):
    """``ask(part, request type, request, reply type, wait_s)`` (a reply or None) and ``cancel()``
    for one goal of a Nav2 action on ``session``."""
    from bridge import dock_action as da

    def ask(part: str, msgtype: str, request: Any, reply_type: str, wait_s: float) -> Any | None:
        payload = msgs.serialize(request, msgtype)
        key = da.action_key(part, namespace, prefix, action)
        for reply in session.get(key, payload=payload, timeout=wait_s):
            if reply.ok is not None:
                return msgs.deserialize(reply.ok.payload.to_bytes(), reply_type)
        return None

    def cancel() -> None:
        info = msgs.make("action_msgs/msg/GoalInfo", goal_id=da.uuid_msg(goal_id), stamp=da.time_msg(0.0))
        req = msgs.make(msgs.CANCEL_GOAL_REQUEST, goal_info=info)
        ask("cancel_goal", msgs.CANCEL_GOAL_REQUEST, req, msgs.CANCEL_GOAL_RESPONSE, 2.0)

    return ask, cancel


def undock(
    connect: list[str],
    timeout_s: float = 60.0,
    namespace: str = "scout",
    prefix: str = "",
    goal_id: bytes | None = None,
) -> tuple[str, int]:
    """Back out of the dock through Nav2's ``UndockRobot`` action; (``undocked`` or
    ``failed:<code>``, exit status). Ctrl-C and ``timeout_s`` cancel the goal."""
    from bridge import dock_action as da

    session = open_client(connect, "robot undock")
    goal_id = goal_id or os.urandom(16)
    ask, cancel = _action_calls(session, da.UNDOCK_ACTION, namespace, prefix, goal_id)
    result, error_code = "failed:controller_lost", da.UNKNOWN_ERROR
    try:
        goal = msgs.make(
            "nav2_msgs/action/UndockRobot_Goal", dock_type="", max_undocking_time=float(timeout_s)
        )
        request = msgs.make(msgs.UNDOCK_ROBOT_SEND_GOAL_REQUEST, goal_id=da.uuid_msg(goal_id), goal=goal)
        types = (msgs.UNDOCK_ROBOT_SEND_GOAL_REQUEST, msgs.UNDOCK_ROBOT_SEND_GOAL_RESPONSE)
        sent = ask("send_goal", types[0], request, types[1], 5.0)
        if sent is None:
            print("undock: no UndockRobot server answered (is `cosim robot up` running?)", flush=True)
        elif not sent.accepted:
            result = "failed:rejected"
        else:
            print("undock: goal accepted", flush=True)
            req = msgs.make(msgs.UNDOCK_ROBOT_GET_RESULT_REQUEST, goal_id=da.uuid_msg(goal_id))
            got = ask(
                "get_result",
                msgs.UNDOCK_ROBOT_GET_RESULT_REQUEST,
                req,
                msgs.UNDOCK_ROBOT_GET_RESULT_RESPONSE,
                timeout_s,
            )
            if got is None:
                cancel()
                result = "failed:timeout"
            else:
                error_code = int(got.result.error_code)
                ok = got.result.success
                result = "undocked" if ok else f"failed:{da.ERROR_NAMES.get(error_code, error_code)}"
    except KeyboardInterrupt:
        cancel()
        result = "failed:cancelled"
    finally:
        session.close()
    print(f"undock: {result} (Nav2 error {error_code} {da.ERROR_NAMES.get(error_code, '')})", flush=True)
    return result, 0 if result == "undocked" else 1


def dock(
    connect: list[str],
    timeout_s: float = 300.0,
    silence_s: float = 0.5,
    namespace: str = "scout",
    prefix: str = "",
    goal_id: bytes | None = None,
) -> tuple[str, int]:
    """Dock as Nav2 clients do: a ``DockRobot`` goal to the robot's action server
    (:mod:`bridge.dock_action`), its feedback, its result; returns (result, exit status).

    The result is ``docked`` or ``failed:<code>``: the controller's typed failure, which this
    client also follows on ``dock/status`` for its request, ``controller_lost`` when the server
    aborted a goal the controller stopped answering (or the goal's status and feedback stopped for
    ``silence_s`` plus a second: a dead server), or Nav2's error name otherwise. Ctrl-C and
    ``timeout_s`` cancel the goal, so the robot never docks on unsupervised.
    """
    from bridge import dock_action as da

    session = open_client(connect, "robot dock")
    goal_id = goal_id or os.urandom(16)
    rid = da.request_id_of(goal_id)
    state: dict[str, Any] = {"phase": None, "code": None, "feedback": None, "heard": None}
    lock = threading.Lock()

    def on_status(sample) -> None:
        try:
            st = msgs.decode(sample.payload.to_bytes(), msgs.DOCK_STATUS)
        except msgs.MessageError:
            return
        if st.request_id != rid:
            return
        with lock:
            state["heard"] = time.monotonic()
            if st.phase != state["phase"]:
                state["phase"] = st.phase
                print(f"dock: {st.phase} {st.message}", flush=True)
            if st.phase in ("docked", "failed"):
                state["code"] = "docked" if st.phase == "docked" else (st.result_code or "unknown")

    def on_feedback(sample) -> None:
        try:
            fb = msgs.deserialize(sample.payload.to_bytes(), msgs.DOCK_ROBOT_FEEDBACK)
        except msgs.MessageError:
            return
        if bytes(fb.goal_id.uuid) != goal_id:
            return
        seen = (int(fb.feedback.state), int(fb.feedback.num_retries))
        with lock:
            state["heard"] = time.monotonic()
            if seen != state["feedback"]:
                state["feedback"] = seen
                name = da.FEEDBACK_NAMES.get(seen[0], str(seen[0]))
                print(f"dock: feedback {name}, retries {seen[1]}", flush=True)

    subs = [
        session.declare_subscriber(resolve_key("dock/status", namespace, prefix), on_status),
        session.declare_subscriber(da.action_key("feedback", namespace, prefix), on_feedback),
    ]

    ask, cancel = _action_calls(session, da.ACTION, namespace, prefix, goal_id)

    result, error_code, retries = "failed:controller_lost", da.UNKNOWN_ERROR, 0
    try:
        time.sleep(0.3)  # the subscriptions reach the router before the goal goes out
        # The stack docks to the dock its policy sees: no dock id or pose to give.
        goal = msgs.make(
            "nav2_msgs/action/DockRobot_Goal",
            use_dock_id=False,
            dock_id="",
            dock_pose=msgs.pose_stamped(0.0, 0.0, 0.0, 0.0, ""),
            dock_type="",
            max_staging_time=0.0,
            navigate_to_staging_pose=False,
        )
        sent = ask(
            "send_goal",
            msgs.DOCK_ROBOT_SEND_GOAL_REQUEST,
            msgs.make(msgs.DOCK_ROBOT_SEND_GOAL_REQUEST, goal_id=da.uuid_msg(goal_id), goal=goal),
            msgs.DOCK_ROBOT_SEND_GOAL_RESPONSE,
            5.0,
        )
        if sent is None:
            print("dock: no DockRobot server answered (is `cosim robot up` running?)", flush=True)
        elif not sent.accepted:
            result = "failed:rejected"
            print("dock: goal rejected (another docking goal is running)", flush=True)
        else:
            print(f"dock: goal accepted (docking request {rid})", flush=True)
            box: dict[str, Any] = {}
            req = msgs.make(msgs.DOCK_ROBOT_GET_RESULT_REQUEST, goal_id=da.uuid_msg(goal_id))
            waiter = threading.Thread(
                target=lambda: box.update(
                    r=ask(
                        "get_result",
                        msgs.DOCK_ROBOT_GET_RESULT_REQUEST,
                        req,
                        msgs.DOCK_ROBOT_GET_RESULT_RESPONSE,
                        timeout_s,
                    )
                ),
                daemon=True,
            )
            waiter.start()
            deadline = time.monotonic() + timeout_s
            lost = False
            while waiter.is_alive() and time.monotonic() < deadline:
                waiter.join(0.05)
                with lock:
                    heard = state["heard"]
                # The server aborts a goal whose controller is silent; this catches a dead server.
                if heard is not None and time.monotonic() - heard > silence_s + 1.0 and waiter.is_alive():
                    lost = True
                    break
            got = box.get("r")
            if got is None:
                cancel()  # giving up must not leave the robot docking unsupervised
                result = "failed:controller_lost" if lost else "failed:timeout"
            else:
                error_code, retries = int(got.result.error_code), int(got.result.num_retries)
                time.sleep(0.1)  # the last dock/status, sent before the result, may still be in flight
                with lock:
                    code = state["code"]
                if got.result.success:
                    result = "docked"
                elif code is not None:
                    result = f"failed:{code}"
                elif got.status == da.STATUS_ABORTED and error_code == da.UNKNOWN_ERROR:
                    result = "failed:controller_lost"
                else:
                    result = f"failed:{da.ERROR_NAMES.get(error_code, error_code)}"
    except KeyboardInterrupt:
        cancel()
        result = "failed:cancelled"
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
    print(
        f"dock: {result} (Nav2 error {error_code} {da.ERROR_NAMES.get(error_code, '')}, retries {retries})",
        flush=True,
    )
    return result, 0 if result == "docked" else 1


def record(
    out_dir: str | Path,
    connect: list[str],
    duration_s: float | None,
    namespace: str = "scout",
    prefix: str = "",
) -> Path:
    """One MCAP of every robot topic (the recorder's type table) until Ctrl-C or ``duration_s``.

    ``prefix``: the key prefix a bridge puts in front of every topic (``--prefix``); it is taken
    off again, so the recording names the topics as the simulator's recordings do."""

    from bridge.record import McapRecorder
    from runtime.recorder import topic_types

    out = Path(out_dir)
    # The router first: with none, nothing is created (no empty folder, no stub MCAP).
    session = open_client(connect, "robot record")
    try:
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"robot_{time.strftime('%Y%m%d-%H%M%S')}.mcap"
        rec = McapRecorder(path)
    except BaseException:
        session.close()
        raise
    types = topic_types(namespace)
    lock = threading.Lock()
    counts: dict[str, int] = defaultdict(int)

    strip = prefix.strip("/") + "/" if prefix.strip("/") else ""

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        if strip:
            if not key.startswith(strip):
                return
            key = key[len(strip) :]
        msgtype = types.get(key)
        if msgtype is None:
            return
        now_ns = time.time_ns()
        with lock:
            rec.write(key, msgtype, sample.payload.to_bytes(), log_time_ns=now_ns, publish_time_ns=now_ns)
            counts[key] += 1

    sub = session.declare_subscriber("**", on_sample)
    stop = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stop.wait(duration_s) if duration_s else stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        sub.undeclare()
        session.close()
        with lock:
            rec.close()
    log.info("recorded %s: %s", path, dict(counts))
    print(f"recorded {sum(counts.values())} messages on {len(counts)} topics -> {path}")
    return path
