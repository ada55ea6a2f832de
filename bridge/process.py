"""Run one node as its own OS process over Zenoh.

    python -m bridge.process --node policies.nodes:ControllerNode --params '{}' \
        --connect tcp/127.0.0.1:7447 --mode lockstep --seed 7

One Zenoh session per process (client of the launcher's router). The process holds a
liveliness token ``<prefix>/_cosim/alive/<node>`` and sends an application heartbeat
``<prefix>/_cosim/heartbeat/<node>`` every 0.2 s from its own thread, so a hung process
(SIGSTOP) is seen within 1.5 s while the Zenoh lease alone would take ~10 s.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from bridge import messages as msgs
from bridge.link import LinkFault
from bridge.malloc import tune_malloc
from bridge.node import Node, NodeRuntime
from bridge.transport import ZenohTransport, resolve_key
from bridge.zenoh_config_file import ZENOH_CONFIG_HELP, ZenohConfigError, overlay_from_arg

log = logging.getLogger(__name__)

HEARTBEAT_PERIOD_S = 0.2
TICK_KEY = "/sim/tick"
TICK_ACK_KEY = "/sim/tick_ack"
SHUTDOWN_KEY = "/_cosim/shutdown"


def control_key(name: str, prefix: str) -> str:
    return resolve_key(name, "", prefix)


def load_node_class(spec: str) -> type[Node]:
    """``package.module:ClassName`` -> the class, with an error that says what was wrong."""
    if ":" not in spec:
        raise ValueError(f"--node must look like package.module:ClassName, got {spec!r}")
    mod_name, cls_name = spec.split(":", 1)
    module = importlib.import_module(mod_name)
    try:
        cls = getattr(module, cls_name)
    except AttributeError:
        raise ValueError(f"module {mod_name!r} has no class {cls_name!r}") from None
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise ValueError(f"{spec!r} is not a bridge.node.Node subclass")
    return cls


class ProcessPresence:
    """Liveliness token + heartbeat thread for one process."""

    def __init__(self, transport: ZenohTransport, node_name: str):
        self.transport = transport
        self.node_name = node_name
        prefix = transport.prefix
        transport.liveliness_token(control_key(f"/_cosim/alive/{node_name}", prefix))
        self._pub = transport.session.declare_publisher(control_key(f"/_cosim/heartbeat/{node_name}", prefix))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="heartbeat", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        seq = 0
        while not self._stop.is_set():
            hb = msgs.make(
                msgs.HEARTBEAT, node=self.node_name, pid=os.getpid(), seq=seq, wall_time=time.time()
            )
            try:
                self._pub.put(msgs.serialize(hb))
            except Exception:
                return
            seq += 1
            self._stop.wait(HEARTBEAT_PERIOD_S)

    def close(self) -> None:
        self._stop.set()


class StopFlag:
    """Set by SIGTERM/SIGINT or a shutdown message; the main loop checks it."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.reason = ""

    def set(self, reason: str) -> None:
        self.reason = self.reason or reason
        self.event.set()

    def install_signal_handlers(self) -> None:
        def handler(signum, _frame):
            self.set(signal.Signals(signum).name)

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)


def run_participant(
    runtime: NodeRuntime,
    transport: ZenohTransport,
    stop: StopFlag,
    on_ready: Callable[[], None] | None = None,
    realtime_clock: Callable[[], float] | None = None,
) -> None:
    """Lockstep: handle every Tick and acknowledge it. Realtime: step on the wall clock.

    ``on_ready`` runs once every subscription is declared; it declares the liveliness
    token, so the master never sends a tick to a participant that cannot hear it yet.
    """
    prefix = transport.prefix
    session = transport.session
    # queue.Queue, not SimpleQueue: in CPython 3.11 SimpleQueue.get(timeout) interrupted by a signal
    # (SIGTERM here) near its deadline can block forever.
    ticks: queue.Queue = queue.Queue()
    session_entities: list[Any] = []
    session_entities.append(
        session.declare_subscriber(control_key(SHUTDOWN_KEY, prefix), lambda s: stop.set("shutdown message"))
    )
    if runtime.lockstep:
        session_entities.append(
            session.declare_subscriber(
                control_key(TICK_KEY, prefix), lambda s: ticks.put(s.payload.to_bytes())
            )
        )
        import zenoh

        ack_pub = session.declare_publisher(
            control_key(TICK_ACK_KEY, prefix), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        if on_ready:
            on_ready()
        while not stop.event.is_set():
            try:
                raw = ticks.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                tick = msgs.decode_tick(raw)
            except msgs.MessageError as err:
                log.error("bad tick message: %s", err)
                continue
            counts = runtime.handle_tick(tick.tick, tick.stamp_s, tick.expected, tick.tick + 1)
            ack_pub.put(msgs.encode_tick_ack(runtime.node.name, tick.tick, counts, runtime.step_wall_s))
    else:
        clock_state = {"t": None}

        def on_clock(sample) -> None:
            with contextlib.suppress(msgs.MessageError):
                clock_state["t"] = msgs.stamp_s(msgs.decode(sample.payload.to_bytes(), msgs.CLOCK).clock)

        session_entities.append(session.declare_subscriber(control_key("/sim/clock", prefix), on_clock))
        if on_ready:
            on_ready()
        while not stop.event.is_set():
            now = clock_state["t"]
            if now is None:
                # No simulator: robot time is the system clock (what ROS 2 drivers stamp with).
                now = realtime_clock() if realtime_clock else time.time()
            runtime.poll_realtime(now)
            period = runtime.node.period_s or 0.01
            stop.event.wait(min(period, 0.05))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run one cosim node as its own process over Zenoh.")
    parser.add_argument("--node", required=True, help="package.module:ClassName of a bridge.node.Node")
    parser.add_argument("--params", default="{}", help="JSON object of keyword arguments for the node")
    parser.add_argument(
        "--connect", action="append", default=[], help="Zenoh endpoint, e.g. tcp/127.0.0.1:7447"
    )
    parser.add_argument("--prefix", default="", help="key prefix of this run")
    parser.add_argument("--namespace", default="scout", help="robot namespace of relative topic names")
    parser.add_argument(
        "--seed", type=int, default=0, help="the run's seed (the node's generator derives from it)"
    )
    parser.add_argument(
        "--mode",
        choices=["lockstep", "realtime"],
        default="lockstep",
        help="lockstep ticks or the wall clock",
    )
    parser.add_argument("--link-faults", default="[]", help="JSON list of link faults this process applies")
    parser.add_argument(
        "--remap", default="{}", help='JSON object of topic remappings, e.g. {"cmd_vel": "/cmd_vel"}'
    )
    parser.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_CONFIG_HELP)
    parser.add_argument("--log-level", default="INFO", help="logging level (DEBUG, INFO, WARNING, ...)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    tune_malloc()
    try:
        cls = load_node_class(args.node)
        params = json.loads(args.params)
        node = cls(**params)
        faults = [LinkFault(**f) for f in json.loads(args.link_faults)]
        remap = json.loads(args.remap)
        if not isinstance(remap, dict) or not all(isinstance(v, str) for v in remap.values()):
            raise ValueError(f"--remap must be a JSON object of topic names, got {args.remap!r}")
        overlay = overlay_from_arg(args.zenoh_config, args.connect)
    except ZenohConfigError as err:
        log.error("cannot start node %s: %s", args.node, err)
        return 2
    except (ValueError, TypeError, ImportError, json.JSONDecodeError) as err:
        log.error("cannot start node %s: %s", args.node, err)
        return 2
    stop = StopFlag()
    stop.install_signal_handlers()
    transport = ZenohTransport.open(args.connect, prefix=args.prefix, overlay=overlay)
    try:
        runtime = NodeRuntime(
            node,
            transport,
            namespace=args.namespace,
            seed=args.seed,
            lockstep=args.mode == "lockstep",
            link_faults=faults,
            remap=remap,
        )
    except ValueError as err:
        log.error("cannot start node %s: %s", args.node, err)
        transport.close()
        return 2
    presence: list[ProcessPresence] = []
    try:
        run_participant(
            runtime, transport, stop, on_ready=lambda: presence.append(ProcessPresence(transport, node.name))
        )
    finally:
        runtime.shutdown()
        for p in presence:
            p.close()
        time.sleep(0.05)  # let the last (zero-velocity) messages leave
        transport.close()
    log.info("%s stopped (%s)", node.name, stop.reason or "done")
    return 0


if __name__ == "__main__":
    sys.exit(main())
