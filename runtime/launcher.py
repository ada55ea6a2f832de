"""Launcher / supervisor: start a run's processes, watch them, stop them cleanly.

The launcher holds the Zenoh router of a local run (a session in router mode listening on
loopback port 0: the system picks a free port at bind time and the launcher reads it back, so
two runs started at once never race for one port), starts every process of the launch
description in its own process group with ``--connect`` pointing at that router, streams their
logs with a ``[name]`` prefix, and detects death (exit code or signal, within 0.1 s) and hangs
(no heartbeat for 1.5 s after the first one, e.g. SIGSTOP; a process that never sends a first
heartbeat is reported after ``startup_timeout_s``). On Ctrl-C / SIGTERM / exit it sends a
shutdown message, then SIGTERM, then SIGKILL to each process group: no orphans. ``router=``
joins an existing router (``zenohd`` on another host, or another launcher) instead of hosting
one.

Launch description (YAML or dict)::

    nodes:
      - name: world                 # must equal the node's own name
        module: cosim.sim.world_process # run as `python -m module ARGS`, or:
      - name: controller
        node: policies.nodes:ControllerNode   # any bridge.node.Node, via bridge.process
        params: {max_speed: 0.8}
        restart: on_failure         # never (default) | on_failure | always
        max_restarts: 2
        remap: {cmd_vel: /cmd_vel}  # the node's topic -> the name used on the wire (ROS remapping)
        zenoh_config: zenoh/controller.json5  # this process's --zenoh-config (relative: to this file)

``zenoh_config=`` is the launcher's own session's configuration file (for a local run, the
router's: TLS listener, access control); ``node_zenoh_config=`` is every child's, a file, or a
folder holding ``<node name>.json5`` per node (each process its own certificate); a node's
``zenoh_config`` entry wins over both. Every file is checked when the Launcher is made.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bridge import messages as msgs
from bridge.process import SHUTDOWN_KEY, control_key
from bridge.transport import listening_endpoints, local_endpoint, zenoh_config
from bridge.zenoh_config_file import ZenohOverlay, load_zenoh_overlay

log = logging.getLogger(__name__)

HANG_TIMEOUT_S = 1.5
POLL_S = 0.05
STARTUP_TIMEOUT_S = 30.0
LOCAL_LISTEN = "tcp/127.0.0.1:0"  # port 0: bound by the system, read back after the session opens


class LaunchError(ValueError):
    pass


@dataclass
class NodeSpec:
    name: str
    node: str | None = None
    module: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    args: list[str] = field(default_factory=list)
    restart: str = "never"
    max_restarts: int = 3
    link_faults: list[dict[str, Any]] = field(default_factory=list)
    remap: dict[str, str] = field(default_factory=dict)  # topic name -> name it uses instead
    zenoh_config: str | None = None  # the process's --zenoh-config file

    def __post_init__(self) -> None:
        if (self.node is None) == (self.module is None):
            raise LaunchError(f"node {self.name!r}: give exactly one of 'node' (module:Class) or 'module'")
        if not isinstance(self.remap, dict) or not all(
            isinstance(k, str) and isinstance(v, str) and v for k, v in self.remap.items()
        ):
            raise LaunchError(
                f"node {self.name!r}: remap must map topic names to topic names, got {self.remap!r}"
            )
        if self.restart not in ("never", "on_failure", "always"):
            raise LaunchError(
                f"node {self.name!r}: restart must be never|on_failure|always, got {self.restart!r}"
            )


def load_launch(source: str | Path | dict) -> list[NodeSpec]:
    """Node specs of a launch description (a YAML file, bounded: :mod:`bridge.config_files`)."""
    from bridge.config_files import ConfigFileError, load_config

    try:
        data = source if isinstance(source, dict) else load_config(source, "launch description")
    except ConfigFileError as err:
        raise LaunchError(str(err)) from None
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list):
        raise LaunchError(f"{source}: a launch description needs a 'nodes' list")
    specs = []
    for i, entry in enumerate(data["nodes"]):
        unknown = set(entry) - set(NodeSpec.__dataclass_fields__)
        if unknown:
            raise LaunchError(f"{source}: nodes[{i}] has unknown keys {sorted(unknown)}")
        spec = NodeSpec(**entry)
        if spec.zenoh_config and not isinstance(source, dict):
            # Relative to the launch file, so a robot profile folder works from any directory.
            spec.zenoh_config = str((Path(source).parent / spec.zenoh_config).resolve())
        specs.append(spec)
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise LaunchError(f"{source}: duplicate node names in {names}")
    return specs


def free_tcp_port() -> int:
    """A port free now; it may be taken before it is bound (prefer listening on port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class NodeFailure:
    name: str
    kind: str  # exited | signal | hung
    detail: str
    wall_time: float

    def code(self) -> str:
        return f"node_died:{self.name}" if self.kind != "hung" else f"node_hung:{self.name}"


@dataclass
class _Proc:
    spec: NodeSpec
    popen: subprocess.Popen
    started: float
    restarts: int = 0
    last_heartbeat: float = 0.0
    heartbeat_seen: bool = False  # the hang rule starts with the first heartbeat
    reported: bool = False
    restart_pending: bool = False
    stopped_on_purpose: bool = False


class Launcher:
    def __init__(
        self,
        specs: list[NodeSpec],
        *,
        prefix: str = "",
        namespace: str = "scout",
        seed: int = 0,
        mode: str = "lockstep",
        log_dir: Path | None = None,
        echo_logs: bool = True,
        on_failure: Callable[[NodeFailure], None] | None = None,
        env: dict[str, str] | None = None,
        router: str | None = None,
        startup_timeout_s: float = STARTUP_TIMEOUT_S,
        handle_signals: bool = True,
        zenoh_config: str | Path | None = None,
        node_zenoh_config: str | Path | None = None,
    ):
        """``router``: endpoint of an existing Zenoh router to join (the launcher then holds a
        client session instead of a router). ``handle_signals``: when started from the main
        thread, SIGINT/SIGTERM raise there (KeyboardInterrupt / SystemExit) so a ``with``
        block shuts every child down; repeated signals during shutdown are ignored.
        ``zenoh_config``: this session's configuration file; ``node_zenoh_config``: the
        children's, a file or a folder of ``<name>.json5`` (module docstring). A bad file raises
        :class:`bridge.zenoh_config_file.ZenohConfigError` here, before anything starts."""
        self.specs = specs
        self.prefix = prefix
        self.namespace = namespace
        self.seed = seed
        self.mode = mode
        self.log_dir = log_dir
        self.echo_logs = echo_logs
        self.on_failure = on_failure
        self.env = env or {}
        self.router = router
        self.startup_timeout_s = startup_timeout_s
        self.handle_signals = handle_signals
        self._old_handlers: dict[int, Any] = {}
        self.overlay: ZenohOverlay | None = load_zenoh_overlay(zenoh_config) if zenoh_config else None
        self.node_config_files = {s.name: self._node_config_file(s, node_zenoh_config) for s in specs}
        for path in self.node_config_files.values():
            if path is not None:
                load_zenoh_overlay(path)  # checked now: a bad file must stop the run before it starts
        self.port: int | None = None  # the router's port, known once start() has bound it
        self.endpoint = router or ""  # what the children connect to; set by start() for our own router
        self.session = None
        self.procs: dict[str, _Proc] = {}
        self.failures: list[NodeFailure] = []
        self.alive: set[str] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._monitor: threading.Thread | None = None
        self._subs: list[Any] = []

    @staticmethod
    def _node_config_file(spec: NodeSpec, default: str | Path | None) -> str | None:
        if spec.zenoh_config:
            return spec.zenoh_config
        if default is None:
            return None
        default = Path(default)
        if default.is_dir():
            per_node = default / f"{spec.name}.json5"
            if not per_node.is_file():
                raise LaunchError(f"node {spec.name!r}: no {per_node} in the --node-zenoh-config folder")
            return str(per_node.resolve())
        return str(default.resolve())

    def _open_router(self):
        """Our own router: listening where the configuration says (loopback port 0 by default)."""
        import zenoh

        session = zenoh.open(
            zenoh_config(mode="router", listen=[LOCAL_LISTEN], overlay=self.overlay, adminspace=True)
        )
        endpoint = local_endpoint(listening_endpoints(session))
        if endpoint is None:
            session.close()
            raise LaunchError(
                "cannot tell where the launcher's router listens: no listen/endpoints, or its admin "
                "space (which reports the bound port) was turned off by the Zenoh configuration"
            )
        self.endpoint = endpoint
        with contextlib.suppress(ValueError):
            self.port = int(endpoint.rsplit(":", 1)[1].split("#", 1)[0])
        return session

    # --- lifecycle ---

    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    def start(self) -> None:
        import zenoh

        if self.handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        try:
            if self.router:
                self.session = zenoh.open(
                    zenoh_config(mode="client", connect=[self.router], overlay=self.overlay)
                )
            else:
                self.session = self._open_router()
            self._subs.append(
                self.session.liveliness().declare_subscriber(
                    control_key("/_cosim/alive/*", self.prefix), self._on_alive, history=True
                )
            )
            self._subs.append(
                self.session.declare_subscriber(
                    control_key("/_cosim/heartbeat/*", self.prefix), self._on_heartbeat
                )
            )
            for spec in self.specs:
                self._spawn(spec)
        except BaseException:
            self.shutdown()  # children already started, signal handlers, session: undo all
            raise
        self._monitor = threading.Thread(target=self._watch, name="launcher-monitor", daemon=True)
        self._monitor.start()

    def _on_signal(self, signum: int, _frame) -> None:
        if self._stop.is_set():
            log.warning(
                "%s during shutdown ignored; still stopping the children", signal.Signals(signum).name
            )
            return
        log.warning("%s: shutting down", signal.Signals(signum).name)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)

    def command_for(self, spec: NodeSpec) -> list[str]:
        common = ["--connect", self.endpoint, "--prefix", self.prefix, "--seed", str(self.seed)]
        config_file = self.node_config_files.get(spec.name)
        if config_file:
            common += ["--zenoh-config", config_file]
        if spec.node is not None:
            return [
                sys.executable,
                "-m",
                "bridge.process",
                "--node",
                spec.node,
                "--params",
                json.dumps(spec.params),
                "--namespace",
                self.namespace,
                "--mode",
                self.mode,
                "--link-faults",
                json.dumps(spec.link_faults),
                "--remap",
                json.dumps(spec.remap),
                *common,
                *spec.args,
            ]
        return [sys.executable, "-m", str(spec.module), *common, *spec.args]

    def _spawn(self, spec: NodeSpec, restarts: int = 0) -> None:
        env = {**os.environ, **self.env, "PYTHONUNBUFFERED": "1"}
        popen = subprocess.Popen(
            self.command_for(spec),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # own process group: we can signal the whole tree
            env=env,
            text=True,
            bufsize=1,
        )
        proc = _Proc(spec, popen, time.monotonic(), restarts=restarts, last_heartbeat=time.monotonic())
        with self._lock:
            self.procs[spec.name] = proc
        threading.Thread(target=self._pump, args=(spec.name, popen), daemon=True).start()

    def _pump(self, name: str, popen: subprocess.Popen) -> None:
        sink = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            sink = open(self.log_dir / f"{name}.log", "a")  # noqa: SIM115 - closed below
        try:
            for line in popen.stdout:  # type: ignore[union-attr]
                if sink:
                    sink.write(line)
                    sink.flush()
                if self.echo_logs:
                    sys.stderr.write(f"[{name}] {line}")
        finally:
            if sink:
                sink.close()

    def _on_alive(self, sample) -> None:
        import zenoh

        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)

    def _on_heartbeat(self, sample) -> None:
        try:
            hb = msgs.decode(sample.payload.to_bytes(), msgs.HEARTBEAT)
        except msgs.MessageError:
            return
        with self._lock:
            proc = self.procs.get(hb.node)
            if proc is not None and proc.popen.pid == hb.pid:
                proc.last_heartbeat = time.monotonic()
                proc.heartbeat_seen = True

    def wait_alive(self, timeout_s: float = 30.0, names: list[str] | None = None) -> None:
        """Until every named node holds its liveliness token and its current process has sent a
        heartbeat. Raises :class:`LaunchError` naming the node if one failed for good meanwhile
        (a node being restarted is waited for)."""
        names = names or [s.name for s in self.specs]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                missing = [
                    n
                    for n in names
                    if n not in self.alive
                    or not self.procs[n].heartbeat_seen
                    or self.procs[n].popen.poll() is not None
                ]
                dead = [n for n in names if self.procs[n].reported and not self.procs[n].restart_pending]
                details = [f.detail for f in self.failures if f.name in dead]
            if dead:
                raise LaunchError(f"node failed during start-up: {details[-1] if details else dead[0]}")
            if not missing:
                return
            time.sleep(0.02)
        raise LaunchError(f"nodes not alive after {timeout_s:.0f} s: {missing}")

    # --- supervision ---

    def _record(self, failure: NodeFailure) -> None:
        log.error("node %s %s: %s", failure.name, failure.kind, failure.detail)
        with self._lock:
            self.failures.append(failure)
        if self.on_failure:
            self.on_failure(failure)

    def _watch(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                procs = list(self.procs.values())
            for proc in procs:
                if proc.reported or proc.stopped_on_purpose:
                    continue
                rc = proc.popen.poll()
                if rc is not None:
                    # restart_pending before reported: wait_alive reads both without the lock.
                    proc.restart_pending = self._wants_restart(proc, rc)
                    proc.reported = True
                    if rc < 0:
                        detail = f"killed by signal {signal.Signals(-rc).name}"
                        kind = "signal"
                    else:
                        detail = f"exited with code {rc}"
                        kind = "exited"
                    if rc != 0 or proc.spec.restart == "always":
                        self._record(
                            NodeFailure(proc.spec.name, kind, f"{proc.spec.name} {detail}", time.time())
                        )
                    if proc.restart_pending:
                        log.warning(
                            "restarting %s (%d/%d)", proc.spec.name, proc.restarts + 1, proc.spec.max_restarts
                        )
                        self._spawn(proc.spec, restarts=proc.restarts + 1)
                elif proc.heartbeat_seen and now - proc.last_heartbeat > HANG_TIMEOUT_S:
                    proc.reported = True
                    self._record(
                        NodeFailure(
                            proc.spec.name,
                            "hung",
                            f"{proc.spec.name} missed heartbeats for {now - proc.last_heartbeat:.1f} s"
                            " (hung or stopped)",
                            time.time(),
                        )
                    )
                elif not proc.heartbeat_seen and now - proc.started > self.startup_timeout_s:
                    proc.reported = True
                    self._record(
                        NodeFailure(
                            proc.spec.name,
                            "hung",
                            f"{proc.spec.name} sent no heartbeat within {self.startup_timeout_s:.0f} s"
                            " of its start",
                            time.time(),
                        )
                    )
            self._stop.wait(POLL_S)

    def _wants_restart(self, proc: _Proc, rc: int) -> bool:
        spec = proc.spec
        wanted = spec.restart == "always" or (spec.restart == "on_failure" and rc != 0)
        return wanted and proc.restarts < spec.max_restarts and not self._stop.is_set()

    def restarts(self, name: str) -> int:
        """How many times ``name`` has been restarted so far."""
        with self._lock:
            return self.procs[name].restarts

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Fault injection: signal one node's process group."""
        with self._lock:
            proc = self.procs[name]
        os.killpg(proc.popen.pid, sig)

    def stop_node(self, name: str, timeout_s: float = 3.0) -> int | None:
        """Stop one node on purpose (SIGTERM, SIGKILL after ``timeout_s``); not a failure, no restart.

        ``cosim robot up`` stops the base this way before everything else, so the zero frame of
        its exit path goes out while the rest of the stack is still there. Returns the exit code.
        """
        with self._lock:
            proc = self.procs[name]
            proc.stopped_on_purpose = True
        if proc.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.popen.pid, signal.SIGCONT)
                os.killpg(proc.popen.pid, signal.SIGTERM)
            try:
                proc.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                log.error("%s did not stop within %.1f s: killing it", name, timeout_s)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.popen.pid, signal.SIGKILL)
                proc.popen.wait(timeout=2.0)
        return proc.popen.returncode

    def pids(self) -> dict[str, int]:
        with self._lock:
            return {n: p.popen.pid for n, p in self.procs.items()}

    def shutdown(self, grace_s: float = 3.0) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self._monitor is not None and self._monitor is not threading.current_thread():
            # The monitor may be spawning a restart right now; let it finish so no child is missed.
            self._monitor.join(timeout=5.0)
        with self._lock:
            procs = list(self.procs.values())
            for p in procs:
                p.stopped_on_purpose = True
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.put(control_key(SHUTDOWN_KEY, self.prefix), b"")
        for p in procs:
            if p.popen.poll() is None:
                try:
                    os.killpg(p.popen.pid, signal.SIGCONT)  # a stopped process cannot handle SIGTERM
                    os.killpg(p.popen.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for p in procs:
            left = max(0.0, deadline - time.monotonic())
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.popen.wait(timeout=left)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.popen.pid, signal.SIGKILL)  # the group, even if the leader already exited
            try:
                p.popen.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                log.error("process %s (pid %d) did not die", p.spec.name, p.popen.pid)
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        if self.session is not None:
            self.session.close()
            self.session = None
        if threading.current_thread() is threading.main_thread():
            for sig, old in self._old_handlers.items():
                signal.signal(sig, old)
            self._old_handlers.clear()
