"""``cosim run``: a scenario file in, a verdict and an explanation out.

Launches the process graph (world, camera, lidar, policy, controller, recorder) as separate
OS processes on one Zenoh router held by this process, lets the world run every episode in
lockstep, injects ``node`` faults (kills) at their sim time, then scores from ground truth
and writes the run folder: report.json, report.md, plots, one MCAP per episode.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import os
import secrets
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from bridge import messages as msgs
from cosim.run.graph import CAN_CHANNEL, GraphSpec, participants, run_in_process
from cosim.run.progress import EpisodeProgress
from cosim.run.report import CameraView, EpisodeResult, EpisodeTrace, RunReport, write_report
from cosim.scenario import KILL_RANDOM, Scenario
from runtime.launcher import Launcher, NodeFailure, NodeSpec

log = logging.getLogger(__name__)

LIVE_URL_FILE = "live_url.txt"  # the recorder writes the live view's URL here once it serves
LOCK_FILE = ".cosim-run.lock"


class RunDirBusy(RuntimeError):
    """Another run is writing into the same run folder."""


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run: its report (finished episodes, the rest ``interrupted``) is written."""

    def __init__(self, report: RunReport, out_dir: Path):
        super().__init__(f"interrupted: report of the finished episodes in {out_dir}")
        self.report, self.out_dir = report, out_dir


def _finished_results(path: Path) -> list[dict]:
    """The episodes a run finished before it was stopped (complete JSON lines only)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:  # the line being written when the run stopped
            break
    return out


def new_run_dir(root: Path, name: str) -> Path:
    """``root/NAME-YYYYmmdd-HHMMSS-xxxxxx``, created exclusively: two runs started in the same
    second (same scenario, same machine) never share a folder."""
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for _ in range(64):
        path = root / f"{name}-{stamp}-{secrets.token_hex(3)}"
        try:
            path.mkdir()  # fails if the name exists: the folder is ours alone
        except FileExistsError:
            continue
        return path
    raise RunDirBusy(f"{root}: could not create a new run folder for {name!r}")


@contextlib.contextmanager
def run_dir_lock(out_dir: Path) -> Iterator[None]:
    """Held for the whole run: a second run given the same ``--out`` stops with an error instead
    of mixing its episodes into this one's (the lock goes with the process, even on SIGKILL)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(out_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise RunDirBusy(f"{out_dir}: another run (pid {holder}) is writing into this folder") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)


def launch_specs(
    graph: GraphSpec,
    out_dir: Path,
    record: bool,
    live_port: int | None = None,
    live_any_port: bool = False,
) -> list[NodeSpec]:
    sc = graph.scenario
    params = graph.node_params()
    link_faults = []
    for f in sc.faults_of("link"):
        d = {k: v for k, v in vars(f.params).items() if v is not None}
        link_faults.append(
            {"at_s": f.at_s, "duration_s": f.duration_s if f.duration_s is not None else math.inf, **d}
        )
    restart: dict[str, str] = {}
    max_restarts: dict[str, int] = {}
    for f in sc.faults_of("node"):
        for name in f.params.candidates():
            restart[name] = "on_failure" if f.params.restart else restart.get(name, "never")
            if f.params.kill == KILL_RANDOM:
                # At most one kill of this fault per episode: it may restart every episode.
                max_restarts[name] = max(max_restarts.get(name, 3), sc.episodes)
    specs = [
        NodeSpec(
            name="camera",
            node="cosim.sim.sensor_nodes:CameraNode",
            params=params["camera"],
            link_faults=link_faults,
            restart=restart.get("camera", "never"),
            max_restarts=max_restarts.get("camera", 3),
        ),
        NodeSpec(
            name="lidar",
            node="cosim.sim.sensor_nodes:LidarNode",
            params=params["lidar"],
            link_faults=link_faults,
            restart=restart.get("lidar", "never"),
            max_restarts=max_restarts.get("lidar", 3),
        ),
        NodeSpec(
            name="policy",
            node="policies.nodes:PolicyNode",
            params=params["policy"],
            link_faults=link_faults,
            restart=restart.get("policy", "never"),
            max_restarts=max_restarts.get("policy", 3),
        ),
        NodeSpec(
            name="controller",
            node="policies.nodes:ControllerNode",
            params=params["controller"],
            link_faults=link_faults,
            restart=restart.get("controller", "never"),
            max_restarts=max_restarts.get("controller", 3),
        ),
        NodeSpec(
            name="world",
            module="cosim.sim.world_process",
            args=[
                "--scenario",
                str(graph.scenario_path),
                "--participants",
                ",".join(participants(graph.base)),
                "--results",
                str(out_dir / "episodes.jsonl"),
                "--episodes",
                str(sc.episodes),
                "--seed",
                str(sc.seed),
                "--base",
                graph.base,
                "--can-channel",
                CAN_CHANNEL,
                "--rejoin",
                ",".join(n for n in participants(graph.base) if restart.get(n) == "on_failure"),
            ],
        ),
    ]
    if graph.base == "can":
        # The robot's own base node, on frames carried to the world's virtual SCOUT.
        specs.insert(
            -1,
            NodeSpec(
                name="base",
                node="bridge.hardware.scout_can:ScoutBaseNode",
                params=params["base"],
                restart=restart.get("base", "never"),
            ),
        )
    if record or live_port is not None:
        args = [
            "--out",
            str(out_dir / "mcap"),
            "--namespace",
            sc.robot.namespace,
            "--images",
            sc.record.images,
            "--jpeg-quality",
            str(sc.record.jpeg_quality),
        ]
        if live_port is not None:
            args += ["--live-port", str(int(live_port)), "--live-url-file", str(out_dir / LIVE_URL_FILE)]
            if live_any_port:
                args.append("--live-any-port")
        if not record:
            args.append("--no-mcap")
        specs.append(
            NodeSpec(
                name="recorder",
                module="runtime.recorder",
                args=args,
                restart=restart.get("recorder", "never"),
                max_restarts=max_restarts.get("recorder", 3),
            )
        )
    return specs


class KillScheduler:
    """Kills nodes at their scenario sim time (episode-relative), watching sim/clock and sim/episode.

    A ``kill: random`` fault's process and time are drawn again at each episode's begin
    (:meth:`cosim.scenario.NodeFault.draw`), so a chaos run kills a different node at a
    different time in every episode, the same ones for the same seed."""

    def __init__(self, launcher: Launcher, scenario: Scenario):
        self.launcher = launcher
        self.faults = [f for f in scenario.faults_of("node")]
        self.seed = scenario.seed
        self.plan: list[tuple[str, float]] = [(f.params.kill, f.at_s) for f in self.faults]
        self.t0 = None
        self.episode = -1
        self.done: set[tuple[int, int]] = set()
        self.events: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        s = launcher.session
        self.subs = (
            []
            if not self.faults
            else [
                s.declare_subscriber("sim/episode", self._on_episode),
                s.declare_subscriber("sim/clock", self._on_clock),
            ]
        )

    def _on_episode(self, sample) -> None:
        ep = msgs.deserialize(sample.payload.to_bytes(), msgs.EPISODE_CONTROL)
        if ep.command == "begin":
            with self.lock:
                self.episode = int(ep.episode)
                self.t0 = json.loads(ep.config_json)["t0"]
                self.plan = [
                    f.params.draw(self.seed, self.episode, i, f.at_s) for i, f in enumerate(self.faults)
                ]

    def _on_clock(self, sample) -> None:
        t = msgs.stamp_s(msgs.deserialize(sample.payload.to_bytes(), msgs.CLOCK).clock)
        with self.lock:
            if self.t0 is None:
                return
            for i, (name, at_s) in enumerate(self.plan):
                key = (self.episode, i)
                if key not in self.done and t - self.t0 >= at_s:
                    self.done.add(key)
                    log.warning("fault: killing %s at episode %d t=%.2f s", name, self.episode, t - self.t0)
                    self.events.append(
                        {"episode": self.episode, "t_s": t - self.t0, "kind": "node", "node": name}
                    )
                    try:
                        self.launcher.kill(name)
                    except (KeyError, ProcessLookupError) as err:
                        log.error("cannot kill %s: %s", name, err)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def run_processes(
    graph: GraphSpec,
    out_dir: Path,
    record: bool = True,
    echo_logs: bool = False,
    wall_limit_s: float | None = None,
    live_port: int | None = None,
    progress: EpisodeProgress | None = None,
    live_any_port: bool = False,
    zenoh_config: Path | None = None,
    node_zenoh_config: Path | None = None,
    monitor: Callable[[Launcher], None] | None = None,
) -> tuple[list[dict], list[NodeFailure], list[dict]]:
    """``monitor(launcher)``: called every 0.1 s while the world runs (``cosim.bench.soak``
    samples the processes with it)."""
    sc = graph.scenario
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / "episodes.jsonl"
    results_path.unlink(missing_ok=True)
    (out_dir / LIVE_URL_FILE).unlink(missing_ok=True)
    specs = launch_specs(graph, out_dir, record, live_port, live_any_port)
    wall_limit_s = wall_limit_s or sc.episodes * (sc.pass_.timeout_s * 4 + 60) + 120
    launcher = Launcher(
        specs,
        namespace=sc.robot.namespace,
        seed=sc.seed,
        mode=sc.mode,
        log_dir=out_dir / "logs",
        echo_logs=echo_logs,
        zenoh_config=zenoh_config,
        node_zenoh_config=node_zenoh_config,
    )
    live_url: str | None = None
    with launcher:
        kills = KillScheduler(launcher, sc)
        world = launcher.procs["world"].popen
        deadline = time.monotonic() + wall_limit_s
        while world.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
            if live_port is not None and live_url is None:
                live_url = _announce_live(out_dir / LIVE_URL_FILE, progress)
            if progress is not None:
                progress.follow(results_path)
            if monitor is not None:
                monitor(launcher)
        if monitor is not None:
            monitor(launcher)  # the last episode's line may have come with the world's exit
        if progress is not None:
            progress.follow(results_path)
        if world.poll() is None:
            log.error("world did not finish within %.0f s; stopping the run", wall_limit_s)
        kills.close()
        events = kills.events
        failures = list(launcher.failures)
    results = (
        [json.loads(line) for line in results_path.read_text().splitlines()] if results_path.exists() else []
    )
    return results, failures, events


def _announce_live(url_file: Path, progress: EpisodeProgress | None) -> str | None:
    """The live view's URL once the recorder serves it (the port it got, if 8765 was taken)."""
    try:
        url = url_file.read_text().strip()
    except FileNotFoundError:
        return None
    text = f"live view: open {url} in Foxglove (Open connection > Foxglove WebSocket)"
    if progress is not None and progress.enabled:
        progress.echo(text)
    else:
        log.info("%s", text)
    return url


def plot_geometry(sc: Scenario) -> tuple[tuple[float, float], CameraView]:
    """The robot's footprint (length, width) and the colour camera's mount and horizontal FOV,
    for the top-down plots: from the robot parameters and the run's camera settings."""
    from cosim.run.graph import camera_extrinsic
    from cosim.sim.sensors.d455 import D455Config, intrinsics_from_fov
    from robots.scout_mini import load_params

    params = load_params()
    cam_to_base = np.asarray(camera_extrinsic(), dtype=float)
    cfg = D455Config()
    width, height = sc.sensors.camera.width, sc.sensors.camera.height
    k = intrinsics_from_fov(width, height, cfg.color_hfov_deg, cfg.color_vfov_deg)
    # The optical axis is the camera frame's z; its direction in the base frame gives the heading.
    view = CameraView(
        x=float(cam_to_base[0, 3]),
        y=float(cam_to_base[1, 3]),
        yaw=math.atan2(cam_to_base[1, 2], cam_to_base[0, 2]),
        hfov_rad=2.0 * math.atan(width / 2.0 / k[0, 0]),
    )
    return (params.body_length_m, params.body_width_m), view


def start_frame(mcap_dir: Path, index: int, namespace: str) -> np.ndarray | None:
    """The episode's first colour frame, taken from its recording (None without one).

    The recording already holds it, and the file is streamed only up to that frame; asking the
    camera process to save a copy would add a second path for the same pixels."""
    path = mcap_dir / f"episode_{index:03d}.mcap"
    if not path.is_file():
        return None
    from runtime.replay import first_image

    try:
        return first_image(path, f"/{namespace}/camera/color/image_raw")
    except Exception:  # a damaged recording must not cost the report
        log.exception("%s: no start frame for the report", path)
        return None


def _episode_objects(
    sc: Scenario, results: list[dict], kill_events: list[dict], mcap_dir: Path | None = None
):
    episodes, traces = [], []
    footprint, camera = plot_geometry(sc) if results else (None, None)
    for r in results:
        failure = r["failure"]
        killed = [e for e in kill_events if e["episode"] == r["index"]]
        if not r["success"] and killed:
            failure = f"node_died:{killed[0]['node']}"
        extra = {k: r[k] for k in ("collided_with", "dock_status", "start_pose", "wall_time_s") if k in r}
        episodes.append(
            EpisodeResult(
                index=r["index"],
                seed=r["seed"],
                success=bool(r["success"]),
                final_position_error_m=r["final_position_error_m"],
                final_heading_error_deg=r["final_heading_error_deg"],
                sim_time_s=r["sim_time_s"],
                path_length_m=r["path_length_m"],
                collisions=r["collisions"],
                failure=failure,
                extra=extra,
            )
        )
        tr = r.get("trace", {})
        gt = np.asarray(tr.get("gt", []), dtype=float).reshape(-1, 3)
        fault_marks = [
            (e["t_s"], f"{e.get('kind')}:{e.get('phase', '')}") for e in r.get("events", []) if "t_s" in e
        ] + [(e["t_s"], f"kill {e['node']}") for e in killed]
        room = r.get("room")
        poly = None
        if room:
            x0, y0, x1, y1 = room
            poly = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        traces.append(
            EpisodeTrace(
                index=r["index"],
                ground_truth=gt,
                times_s=np.asarray(tr.get("t", []), dtype=float),
                dock_pose=tuple(r["dock_pose"]),
                start_pose=tuple(r["start_pose"]),
                executed=_odom_in_world(
                    np.asarray(tr.get("odom", []), dtype=float).reshape(-1, 3), r["start_pose"]
                ),
                planned=[np.asarray(p) for p in r.get("plans", [])],
                obstacles=r.get("obstacles", []),
                faults=fault_marks,
                room=poly,
                footprint=footprint,
                camera=camera,
                start_frame=None
                if mcap_dir is None
                else start_frame(mcap_dir, r["index"], sc.robot.namespace),
            )
        )
    return episodes, traces


def _odom_in_world(odom: np.ndarray, start_pose) -> np.ndarray | None:
    """Wheel odometry drawn from the true start pose, so its drift shows against ground truth."""
    if odom.size == 0:
        return None
    x0, y0, yaw0 = start_pose
    ox, oy, oyaw = odom[0]
    rel = odom[:, :2] - [ox, oy]
    a = yaw0 - oyaw
    c, s = math.cos(a), math.sin(a)
    return np.stack([x0 + c * rel[:, 0] - s * rel[:, 1], y0 + s * rel[:, 0] + c * rel[:, 1]], 1)


def run_scenario(
    sc: Scenario,
    *,
    policy: str | None,
    out_dir: Path,
    in_process: bool = False,
    record: bool = True,
    echo_logs: bool = False,
    live_port: int | None = None,
    progress: EpisodeProgress | None = None,
    base: str = "direct",
    live_any_port: bool = False,
    zenoh_config: Path | None = None,
    node_zenoh_config: Path | None = None,
    monitor: Callable[[Launcher], None] | None = None,
) -> RunReport:
    """Run ``sc`` and write its run folder; ``live_port``: serve the run to Foxglove meanwhile
    (``live_any_port``: on a free port if that one is taken); ``progress``: counts each episode as
    it finishes (a terminal's progress bar); ``base``: ``direct`` (the world obeys cmd_vel) or
    ``can`` (the robot's base node on a virtual SCOUT); ``zenoh_config`` / ``node_zenoh_config``:
    the launcher's and the processes' Zenoh configuration files (:class:`runtime.launcher.Launcher`).
    Raises :class:`RunDirBusy` when another run holds ``out_dir``."""
    if in_process and live_port is not None:
        raise ValueError("run_scenario: the live view needs the multi-process run (the recorder serves it)")
    if in_process and (zenoh_config or node_zenoh_config):
        raise ValueError("run_scenario: Zenoh configuration files need the multi-process run")
    with run_dir_lock(out_dir):
        return _run_scenario(
            sc,
            policy=policy,
            out_dir=out_dir,
            in_process=in_process,
            record=record,
            echo_logs=echo_logs,
            live_port=live_port,
            progress=progress,
            live_any_port=live_any_port,
            zenoh_config=zenoh_config,
            node_zenoh_config=node_zenoh_config,
            monitor=monitor,
            base=base,
        )


def _run_scenario(
    sc: Scenario,
    *,
    policy: str | None,
    out_dir: Path,
    in_process: bool,
    record: bool,
    echo_logs: bool,
    live_port: int | None,
    progress: EpisodeProgress | None,
    live_any_port: bool,
    zenoh_config: Path | None,
    node_zenoh_config: Path | None,
    monitor: Callable[[Launcher], None] | None,
    base: str,
) -> RunReport:
    policy = policy or sc.policy
    graph = GraphSpec(sc, policy, str(Path(sc.source).resolve()) if sc.source else None, base=base)
    t0 = time.perf_counter()
    failures: list[NodeFailure] = []
    kills: list[dict] = []
    interrupted = False
    try:
        if in_process:
            out_dir.mkdir(parents=True, exist_ok=True)
            results_path = out_dir / "episodes.jsonl"
            results_path.unlink(missing_ok=True)
            on_tick = None if progress is None else (lambda _m, world: progress.update_from(world.results))
            results = run_in_process(sc, policy, results_path=results_path, on_tick=on_tick, base=base)
        else:
            results, failures, kills = run_processes(
                graph,
                out_dir,
                record,
                echo_logs,
                live_port=live_port,
                progress=progress,
                live_any_port=live_any_port,
                zenoh_config=zenoh_config,
                node_zenoh_config=node_zenoh_config,
                monitor=monitor,
            )
    except KeyboardInterrupt:
        # The launcher has stopped the processes on its way out; what the world finished is on disk.
        interrupted = True
        results = _finished_results(out_dir / "episodes.jsonl")
        log.warning("interrupted after %d of %d episodes; writing their report", len(results), sc.episodes)
    wall = time.perf_counter() - t0
    mcap_dir = out_dir / "mcap" if record and not in_process else None
    episodes, traces = _episode_objects(sc, results, kills, mcap_dir)
    missing = sc.episodes - len(episodes)
    for i in range(len(episodes), sc.episodes):
        died = next((f for f in failures if f.name == "world"), None)
        episodes.append(
            EpisodeResult(
                index=i,
                seed=sc.seed + i,
                success=False,
                final_position_error_m=math.nan,
                final_heading_error_deg=math.nan,
                sim_time_s=0.0,
                path_length_m=0.0,
                collisions=0,
                failure="interrupted" if interrupted else (died.code() if died else "not_run"),
            )
        )
    sim_total = sum(e.sim_time_s for e in episodes)
    report = RunReport.build(
        scenario=sc.name,
        policy=policy,
        seed=sc.seed,
        mode=sc.mode,
        episodes=episodes,
        criteria=sc.pass_,
        wall_time_s=wall,
        realtime_factor=sim_total / wall if wall > 0 else None,
        extra={
            "node_failures": [vars(f) for f in failures],
            "node_kills": kills,  # node faults as injected: episode, sim time, process
            "episodes_missing": missing,
            "in_process": in_process,
            "base": base,
            "interrupted": interrupted,
        },
    )
    write_report(out_dir, report, traces, sc.pass_)
    if interrupted:
        raise RunInterrupted(report, out_dir)
    return report
