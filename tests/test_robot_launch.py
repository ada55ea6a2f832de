"""The robot's launch description as processes, with the hardware swapped for a bench.

``cosim robot up --fake-base`` starts ``robots/scout_mini/launch_robot.yaml`` unchanged except for
the base node's bus: base node (``ScoutBaseNode``), controller and policy (the marker baseline, which
needs no checkpoint and no oracle) run in realtime mode on the system clock, joined to a Zenoh router
that stands in for the robot's zenoh-bridge-ros2dds. The base node talks CAN protocol v2 to the
simulated SCOUT firmware (:class:`bridge.hardware.fake_scout.FakeScout`) on a python-can virtual bus in
its own process, and logs every frame on that bus (``--can-log``). Camera, aligned depth, LiDAR and
IMU come from an MCAP recorded in simulation, replayed with ``cosim replay --retime`` (stamps rebased
to now, as the drivers stamp with robot time). ``cosim robot dock`` sends the request.

The expected outcome, and why it is that one: the replay is a few seconds of a head-on approach from
2.5 m, and the base is capped at the DWA's 0.35 m/s, so the approach cannot reach the docked pose
before the recording ends (and it could not end ``docked``: the bench firmware's BMS reports no
charger). When the replay ends, the LiDAR goes silent while the controller
is driving: it commands zero at once (``livox/lidar`` stale after 0.5 s) and after ``stale_fail_s``
(2 s) fails the request as ``stale_inputs``, which is not retried. ``cosim robot dock`` is a client
of the DockRobot action server ``robot up`` runs, so it must print
``dock: failed:stale_inputs (Nav2 error 999 UNKNOWN, retries 0)`` and exit 1.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from bridge import messages as msgs
from bridge.hardware.scout_can import ScoutCanProtocol
from robots.scout_mini import LAUNCH_PATH

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
P = ScoutCanProtocol()
SENSOR_KEYS = [
    "/scout/camera/color/image_raw",
    "/scout/camera/color/camera_info",
    "/scout/camera/aligned_depth_to_color/image_raw",
    "/scout/livox/lidar",
    "/scout/livox/imu",
]
# A head-on start 2.5 m from the dock, the marker baseline's camera, no clutter; the episode ends
# (as a timeout) after about 6 s of simulated time: a short recording with the tag in view throughout.
SOURCE_SCENARIO = """\
name: robot_replay_source
description: A short head-on approach whose sensor streams a realtime bench replays.
seed: 0
episodes: 1
mode: lockstep
world:
  scene: living_room
  randomize: {textures: false, lighting: false, clutter: 0}
robot:
  start:
    distance_m: [2.5, 2.5]
    bearing_deg: [0, 0]
    heading_deg: [0, 0]
policy: expert
sensors:
  camera: {width: 480, height: 360, rate_hz: 10}
faults: []
pass:
  timeout_s: 5
"""


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _cosim(*args: str) -> list[str]:
    return [sys.executable, "-m", "cosim.cli", *args]


@pytest.fixture(scope="session")
def sim_recording(tmp_path_factory) -> Path:
    """The camera, depth, LiDAR and IMU of a short simulated approach, recorded once per session."""
    out = tmp_path_factory.mktemp("robot_replay_source")
    scenario = out / "scenario.yaml"
    scenario.write_text(SOURCE_SCENARIO)
    run = subprocess.run(
        _cosim("run", str(scenario), "--out", str(out / "run")),
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=900,
    )
    mcaps = sorted((out / "run" / "mcap").glob("*.mcap"))
    assert mcaps, (
        f"cosim run recorded nothing (exit {run.returncode}):\n{run.stdout[-3000:]}{run.stderr[-3000:]}"
    )
    return mcaps[0]


class Procs:
    """Child processes, each in its own process group; whatever is left is stopped at the end."""

    def __init__(self, logdir: Path):
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen] = {}
        self.lines: dict[str, list[str]] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        p = subprocess.Popen(
            argv,
            cwd=ROOT,
            env={**_env(), "PYTHONUNBUFFERED": "1"},
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.procs[name] = p
        lines = self.lines[name] = []
        log = (self.logdir / f"{name}.log").open("w")

        def pump() -> None:
            for line in p.stdout:  # type: ignore[union-attr]
                lines.append(line.rstrip("\n"))
                log.write(line)
                log.flush()
            log.close()

        threading.Thread(target=pump, daemon=True).start()
        return p

    def wait_line(self, name: str, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hit = next((x for x in self.lines[name] if text in x), None)
            if hit is not None:
                return hit
            assert self.procs[name].poll() is None, f"{name} exited early:\n{self.tail(name)}"
            time.sleep(0.05)
        raise AssertionError(f"{name}: no {text!r} within {timeout_s} s:\n{self.tail(name)}")

    def tail(self, name: str, n: int = 40) -> str:
        return "\n".join(self.lines.get(name, [])[-n:])

    def close(self) -> None:
        """Ctrl-C to each process group, then SIGKILL to whatever is left, the launcher's nodes
        included (they run in sessions of their own, outside the launcher's process group)."""
        for p in reversed(list(self.procs.values())):
            family = _descendants(p.pid)
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(timeout=10)
            for pid, started in family:
                if _start_time(pid) == started:  # still that process, not a reused pid
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(pid, signal.SIGKILL)  # a node the launcher could not stop


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _start_time(pid: int) -> str | None:
    fields = _stat(pid)
    return None if fields is None else fields[19]


def _descendants(pid: int) -> list[tuple[int, str]]:
    """(pid, start time) of every process below ``pid`` now (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").glob("[0-9]*"):
        fields = _stat(int(entry.name))
        if fields is not None:
            children.setdefault(int(fields[1]), []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            started = _start_time(c)
            if started is not None:
                out.append((c, started))
            todo.append(c)
    return out


@pytest.fixture
def procs(tmp_path) -> Iterator[Procs]:
    pr = Procs(tmp_path)
    try:
        yield pr
    finally:
        pr.close()


@pytest.fixture
def router():
    """The robot's Zenoh router (zenoh-bridge-ros2dds on the robot), on a port the system picks."""
    import zenoh

    from bridge.transport import listening_endpoints, local_endpoint, zenoh_config

    session = zenoh.open(zenoh_config(mode="router", listen=["tcp/127.0.0.1:0"], adminspace=True))
    try:
        yield session, local_endpoint(listening_endpoints(session))
    finally:
        session.close()


class Watch:
    """What the operator's side sees on the robot's Zenoh network (arrival times on this host's clock)."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.odom: list[tuple[float, float, float, float]] = []  # (t, x, y, yaw)
        self.states: list[tuple[float, dict]] = []  # (t, base/state)
        self.lidar_t: list[float] = []
        self.status: list[tuple[float, str, str]] = []  # (t, phase, result_code)
        self.subs = [
            session.declare_subscriber("scout/odom", self._odom),
            session.declare_subscriber("scout/base/state", self._state),
            session.declare_subscriber("scout/livox/lidar", self._lidar),
            session.declare_subscriber("scout/dock/status", self._status),
        ]

    def _odom(self, sample) -> None:
        x, y, yaw, _, _ = msgs.odometry_to_tuple(msgs.decode(sample.payload.to_bytes(), msgs.ODOMETRY))
        with self.lock:
            self.odom.append((time.time(), x, y, yaw))

    def _state(self, sample) -> None:
        with self.lock:
            self.states.append(
                (time.time(), json.loads(msgs.decode(sample.payload.to_bytes(), msgs.STRING).data))
            )

    def _lidar(self, sample) -> None:
        with self.lock:
            self.lidar_t.append(time.time())

    def _status(self, sample) -> None:
        st = msgs.decode(sample.payload.to_bytes(), msgs.DOCK_STATUS)
        with self.lock:
            self.status.append((time.time(), st.phase, st.result_code))

    def wait(self, what, timeout_s: float, why: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if what(self):
                    return
            time.sleep(0.05)
        raise AssertionError(f"not within {timeout_s} s: {why}")

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _motion_frames(log: Path) -> list[tuple[float, float, float]]:
    """(timestamp, linear m/s, angular rad/s) of every 0x111 motion command on the bus."""
    out = []
    for frame in can.LogReader(str(log)):
        if frame.arbitration_id == P.motion_command_id and not frame.is_extended_id:
            cmd = P.decode(frame)
            out.append((frame.timestamp, cmd.linear_mps, cmd.angular_radps))
    return out


def _starved(procs: Procs) -> list[str]:
    """The launcher's own reports that a node missed its heartbeats (no CPU for 1.5 s)."""
    return [x for x in procs.lines.get("up", []) if "FAIL  node_hung:" in x]


@pytest.mark.slow
def test_launch_file_docks_on_a_bench_replay_and_ends_typed_with_zero_on_every_exit(
    sim_recording, router, procs, tmp_path
):
    """Realtime processes: on a host that starves them for more than the stack's own limits
    (cmd_vel 0.25 s, policy heartbeat 0.4 s, liveness 1.5 s) the safety paths take over and this
    fails naming the starved process, so it runs in the slow tier, on a quiet machine."""
    try:
        _bench_run(sim_recording, router, procs, tmp_path)
    except AssertionError as err:
        hung = _starved(procs)
        if hung:
            raise AssertionError(f"{err}\n(starved: {hung[0].strip()})") from err
        raise


def _bench_run(sim_recording: Path, router, procs: Procs, tmp_path: Path) -> None:
    session, endpoint = router
    watch = Watch(session)
    can_log = tmp_path / "can0.log"
    try:
        # (3) The real launch description, only the base's bus swapped for the simulated firmware.
        procs.start(
            "up",
            _cosim("robot", "up", "--launch", str(LAUNCH_PATH), "--connect", endpoint, "--fake-base",
                   "--policy", "marker", "--can-log", str(can_log)),
        )  # fmt: skip
        procs.wait_line("up", "robot stack up", timeout_s=180)
        # The CAN-mode handshake happened and feedback flows: the base node says so on base/state.
        watch.wait(
            lambda w: any(s.get("control_mode") == 1 and s.get("protocol_version") == 2 for _, s in w.states),
            60,
            "base/state with control mode 1 (CAN) and protocol v2 from the fake firmware",
        )
        # (5) The request first: the controller waits for a plan (10 s) while the replay starts.
        procs.start("dock", _cosim("robot", "dock", "--connect", endpoint, "--timeout", "180"))
        procs.wait_line("dock", "dock: waiting_for_plan", timeout_s=60)
        t_request = time.time()
        # (4) Camera, depth, LiDAR, IMU from simulation, stamps rebased to now.
        replay = procs.start(
            "replay",
            _cosim("replay", str(sim_recording), "--retime", "--connect", endpoint, "--keys", *SENSOR_KEYS),
        )
        dock = procs.procs["dock"]
        dock.wait(timeout=240)
        result = procs.wait_line("dock", "dock: failed:", timeout_s=5)  # the typed result line
        assert replay.wait(timeout=60) == 0, procs.tail("replay")
        t_result = time.time()
        # The typed result (see the module docstring for why this one).
        # Through the DockRobot action server of `robot up`: the goal aborted with Nav2's UNKNOWN.
        assert result == "dock: failed:stale_inputs (Nav2 error 999 UNKNOWN, retries 0)", procs.tail("dock")
        assert any("dock: goal accepted" in x for x in procs.lines["dock"]), procs.tail("dock")
        assert any("dock: feedback CONTROLLING" in x for x in procs.lines["dock"]), procs.tail("dock")
        assert dock.returncode == 1
        assert any("dock: approach" in x for x in procs.lines["dock"]), procs.tail("dock")
        # The controller keeps commanding zero after the failure: the base keeps sending zero frames.
        watch.wait(
            lambda w: any(t > t_result and s.get("last_cmd") == [0.0, 0.0] for t, s in w.states),
            30,
            "base/state says zero commanded after the failure",
        )
        # Ctrl-C on `up`: the base stops first and its exit path sends a zero frame.
        up = procs.procs["up"]
        t_stop = time.time()
        os.kill(up.pid, signal.SIGINT)
        assert up.wait(timeout=60) == 0, procs.tail("up")
    finally:
        watch.close()

    motion = _motion_frames(can_log)
    moving = [(t, v, w) for t, v, w in motion if v != 0.0 or w != 0.0]
    # The request moved the base: non-zero 0x111 frames on the bus, obeyed by the firmware (odometry).
    assert moving, "no non-zero motion command reached the bus"
    assert all(t >= t_request for t, _, _ in moving)
    assert max(abs(v) for _, v, _ in moving) <= 0.5 + 1e-9  # the launch file's cap
    with watch.lock:
        x0, y0 = watch.odom[0][1:3]
        travelled = max(((x - x0) ** 2 + (y - y0) ** 2) ** 0.5 for _, x, y, _ in watch.odom)
        last_lidar = watch.lidar_t[-1]
        t_failed = next(t for t, phase, _ in watch.status if phase == "failed")
    assert travelled > 0.05, f"the firmware's odometry moved only {travelled:.3f} m"
    # Sensors gone: zero at once (LiDAR stale after 0.5 s; 0.5 s more for a loaded host), long before
    # the typed failure 2 s later.
    last_moving = moving[-1][0]
    assert last_moving - last_lidar < 1.0, (last_moving, last_lidar)
    assert last_moving < t_failed < t_result
    # After the failure and through the shutdown only zero; the last frame on the bus is the base
    # node's exit-path zero.
    after = [(v, w) for t, v, w in motion if t > t_failed]
    assert after and set(after) == {(0.0, 0.0)}
    assert motion[-1][1:] == (0.0, 0.0) and motion[-1][0] >= t_stop  # zero until the base node stopped
    host = [
        f.arbitration_id
        for f in can.LogReader(str(can_log))
        if f.arbitration_id in (P.ctrl_mode_id, P.motion_command_id)
    ]
    assert host[0] == P.ctrl_mode_id and host.count(P.ctrl_mode_id) == 1  # CAN mode requested once, first


def test_the_robot_controller_docks_like_the_simulated_one_for_a_perception_policy():
    """The robot's launch file runs a camera policy; its controller's docking parameters are the
    ones simulation gives every perception policy (plus docking only on the charger's signal),
    but for the acquire turn: on the robot the operator starts with the dock in view."""
    import yaml

    from cosim.run.graph import PERCEPTION_DOCKING

    launch = yaml.safe_load(LAUNCH_PATH.read_text())
    nodes = {n["name"]: n for n in launch["nodes"]}
    assert nodes["policy"]["params"]["policy"] != "expert"
    docking = nodes["controller"]["params"]["docking"]
    same = {k: v for k, v in PERCEPTION_DOCKING.items() if k != "acquire"}
    assert {k: docking.get(k) for k in same} == same
    assert docking["require_contact"] is True and not docking.get("acquire", False)
