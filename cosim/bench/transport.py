"""``cosim bench transport``: the message layer against raw Zenoh, in the same run.

(a) a 640x480 rgb8 + aligned 16UC1 depth pair and (b) a Twist, sent through the node runtime
(``NodeRuntime.publish`` -> Zenoh -> decode + validate in a receiving ``NodeRuntime`` in another
process) vs raw zenoh-python ``put``/subscriber of the same CDR bytes between the same two
processes, with the same congestion settings (BLOCK, express: what lockstep runs use). Latency is
one way, stop-and-wait, measured on the system-wide ``CLOCK_MONOTONIC`` (both processes read the
same clock); throughput is back-to-back sending until the last pair is decoded. Layer and raw are
interleaved in blocks so load from other processes hits both alike. (c) the lockstep tick rate
with 5 no-op participant processes (launched by :class:`~runtime.launcher.Launcher`) and a no-op
master process, vs a raw zenoh ping-pong: one master process publishes 8 bytes, 5 responder
processes answer from their callbacks, the master waits for all 5. Beside the rates, the CPU a
tick costs all processes together (``/proc`` on Linux) vs a raw round, and that CPU over the
cores: with more busy processes than cores, the least a tick can take.

Worker processes are this module: ``python -m cosim.bench.transport _worker ROLE ...``
(internal). All traffic is on a loopback router on a free port, multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import queue
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from bridge import messages as msgs
from bridge.node import Input, Node, NodeIO, NodeRuntime, Output
from bridge.transport import ZenohTransport, resolve_key, zenoh_config
from cosim.bench.figures import figure

log = logging.getLogger(__name__)

RGB = "camera/color/image_raw"
DEPTH = "camera/aligned_depth_to_color/image_raw"
CMD = "cmd_vel"
LAYER_PREFIX = "bench_layer"  # our layer's keys: bench_layer/scout/...
RAW_PREFIX = "bench_raw"  # raw zenoh keys: bench_raw/scout/...
ACK_KEY = "bench_ctl/ack"
READY_KEY = "bench_ctl/ready"
PING_KEY = "bench_ping/ping"
PONG_KEY = "bench_ping/pong"
# The raw-Zenoh baseline of the RGB-D pair figures gets Zenoh's own best local path: its
# transport optimization (off in the runtime's config) copying large puts into a 64 MiB pool.
RAW_SHM_BYTES = 64 * 1024 * 1024
# ack record: kind (0 layer pair, 1 raw pair, 2 layer twist, 3 raw twist), count, CLOCK_MONOTONIC ns
ACK = struct.Struct("<BIQ")
KINDS = {"layer_pair": 0, "raw_pair": 1, "layer_twist": 2, "raw_twist": 3}

GOALS = {
    "pair_latency_ratio": 1.3,
    "twist_latency_ratio": 1.5,
    "lockstep_ticks_per_s": 1000.0,
}


# ---------------------------------------------------------------------------------------------
# transport: nodes used by the sender (this process) and the receiver worker
# ---------------------------------------------------------------------------------------------


class _BenchSource(Node):
    """Outputs of a D455 node and of the controller, published directly (no stepping)."""

    name = "bench_source"
    outputs: ClassVar[list[Output]] = [
        Output(RGB, msgs.IMAGE, "sensor"),
        Output(DEPTH, msgs.IMAGE, "sensor"),
        Output(CMD, msgs.TWIST, "command"),
    ]

    def step(self, io: NodeIO) -> None:
        pass


class _BenchSink(Node):
    name = "bench_sink"
    inputs: ClassVar[list[Input]] = [
        Input(RGB, msgs.IMAGE, queue_size=2),
        Input(DEPTH, msgs.IMAGE, queue_size=2),
        Input(CMD, msgs.TWIST, queue_size=2),
    ]

    def step(self, io: NodeIO) -> None:
        pass


class _TimedRuntime(NodeRuntime):
    """A receiving runtime that acknowledges each decoded depth image / Twist with its time.

    The ack is sent after the runtime's own receive path (decode, validate, queue) and the
    reveal a node's poll would do, so the measured latency covers the whole receive side.
    """

    def __init__(self, *args, ack, **kwargs):
        super().__init__(*args, **kwargs)
        self._ack = ack
        self._depth_key = self.input_keys[DEPTH]
        self._cmd_key = self.input_keys[CMD]
        self._count = {KINDS["layer_pair"]: 0, KINDS["layer_twist"]: 0}

    def _on_raw(self, key: str, payload: bytes, tag: int) -> None:
        super()._on_raw(key, payload, tag)
        self._reveal(None)
        kind = (
            KINDS["layer_pair"]
            if key == self._depth_key
            else KINDS["layer_twist"]
            if key == self._cmd_key
            else None
        )
        if kind is None:
            return
        if self.stats[key].rejected:
            log.error("benchmark message rejected on %s: %s", key, dict(self.stats[key].rejected))
            return
        self._count[kind] += 1
        self._ack(kind, self._count[kind])


def receiver_runtime(transport, ack) -> _TimedRuntime:
    """The receiving side's node runtime on ``transport``, calling ``ack(kind, count)`` per
    decoded depth image / Twist."""
    # The ack reveals as a realtime poll does, but the frames carry sim stamps (0, 1, 2 ... s)
    # that a clock-less receiver would take for stamps from the future: no tolerance check here.
    return _TimedRuntime(_BenchSink(), transport, lockstep=True, ack=ack, future_tolerance_s=math.inf)


def _worker_receiver(connect: str) -> int:
    """Receiver: our runtime on LAYER_PREFIX keys, raw subscribers on RAW_PREFIX keys."""
    import zenoh

    session = zenoh.open(zenoh_config(mode="client", connect=[connect], shm_optimization_bytes=RAW_SHM_BYTES))
    ack_pub = session.declare_publisher(
        ACK_KEY, congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )
    pack = ACK.pack

    def ack(kind: int, count: int) -> None:
        ack_pub.put(pack(kind, count, time.monotonic_ns()))

    transport = ZenohTransport(session, prefix=LAYER_PREFIX)
    runtime = receiver_runtime(transport, ack)
    counts = {KINDS["raw_pair"]: 0, KINDS["raw_twist"]: 0}
    keep: list[bytes] = []

    def on_raw(kind: int):
        def cb(sample) -> None:
            data = sample.payload.to_bytes()  # the copy any Python user needs
            keep[:] = [data]
            if kind >= 0:
                counts[kind] += 1
                ack(kind, counts[kind])

        return cb

    raw = lambda name: resolve_key(name, "scout", RAW_PREFIX)  # noqa: E731
    subs = [
        session.declare_subscriber(raw(RGB), on_raw(-1)),
        session.declare_subscriber(raw(DEPTH), on_raw(KINDS["raw_pair"])),
        session.declare_subscriber(raw(CMD), on_raw(KINDS["raw_twist"])),
    ]
    stop = threading.Event()
    subs.append(session.declare_subscriber("bench_ctl/stop", lambda s: stop.set()))
    token = session.liveliness().declare_token(READY_KEY)
    stop.wait(300.0)
    token.undeclare()
    for s in subs:
        s.undeclare()
    runtime.shutdown()
    transport.close()
    return 0


def _spawn_worker(role: str, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "cosim.bench.transport", "_worker", role, *args]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, start_new_session=True)


def _stop_procs(procs: list[subprocess.Popen], grace_s: float = 3.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=2.0)


def _proc_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (all its threads) from /proc; None off Linux."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def _wait_liveliness(session, key: str, n: int, timeout_s: float) -> None:
    """Block until ``n`` liveliness tokens match ``key`` (workers declare them when ready)."""
    import zenoh

    seen: set[str] = set()
    cond = threading.Condition()

    def on_token(sample) -> None:
        with cond:
            if sample.kind == zenoh.SampleKind.PUT:
                seen.add(str(sample.key_expr))
            cond.notify_all()

    sub = session.liveliness().declare_subscriber(key, on_token, history=True)
    deadline = time.monotonic() + timeout_s
    with cond:
        while len(seen) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                sub.undeclare()
                raise TimeoutError(
                    f"bench: only {len(seen)}/{n} workers ready on {key} after {timeout_s:.0f} s"
                )
            cond.wait(left)
    sub.undeclare()


def _frame_pair(rng: np.random.Generator, t_s: float) -> tuple[Any, Any]:
    """A 640x480 rgb8 image and an aligned 16UC1 depth image (mm), as the D455 node sends."""
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth = rng.integers(300, 6000, (480, 640), dtype=np.uint16)
    return (
        msgs.image_from_array(rgb, t_s, "camera_color_optical_frame", "rgb8"),
        msgs.image_from_array(depth, t_s, "camera_color_optical_frame", "16UC1"),
    )


class _TransportSender:
    """The sending side in this process: our runtime and raw publishers on one session."""

    def __init__(self, session):
        import zenoh

        self.session = session
        self.runtime = NodeRuntime(
            _BenchSource(), ZenohTransport(session, prefix=LAYER_PREFIX), lockstep=True
        )
        raw_pub = lambda name: session.declare_publisher(  # noqa: E731
            resolve_key(name, "scout", RAW_PREFIX),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        self.raw = {RGB: raw_pub(RGB), DEPTH: raw_pub(DEPTH), CMD: raw_pub(CMD)}
        self.acks: queue.Queue = queue.Queue()
        self._sub = session.declare_subscriber(
            ACK_KEY, lambda s: self.acks.put(ACK.unpack(s.payload.to_bytes()))
        )
        self.expected = dict.fromkeys(KINDS.values(), 0)

    def _wait_ack(self, kind: int, timeout_s: float = 10.0) -> int:
        self.expected[kind] += 1
        while True:
            k, count, t_ns = self.acks.get(timeout=timeout_s)
            if k == kind and count == self.expected[kind]:
                return t_ns
            if k != kind or count > self.expected[kind]:
                raise RuntimeError(f"bench: unexpected ack kind={k} count={count}, waiting for {kind}")

    def latency_pair(self, layer: bool, pair: tuple[Any, Any], raw_bytes: tuple[bytes, bytes]) -> float:
        """Seconds from the start of publishing the RGB image to the decoded depth image."""
        t0 = time.monotonic_ns()
        if layer:
            self.runtime.publish(RGB, pair[0])
            self.runtime.publish(DEPTH, pair[1])
        else:
            self.raw[RGB].put(raw_bytes[0])
            self.raw[DEPTH].put(raw_bytes[1])
        t1 = self._wait_ack(KINDS["layer_pair" if layer else "raw_pair"])
        return (t1 - t0) * 1e-9

    def latency_twist(self, layer: bool, msg: Any, raw_bytes: bytes) -> float:
        t0 = time.monotonic_ns()
        if layer:
            self.runtime.publish(CMD, msg)
        else:
            self.raw[CMD].put(raw_bytes)
        t1 = self._wait_ack(KINDS["layer_twist" if layer else "raw_twist"])
        return (t1 - t0) * 1e-9

    def throughput_pairs(
        self, layer: bool, pairs: list[tuple[Any, Any]], raw: list[tuple[bytes, bytes]]
    ) -> float:
        """Pairs per second, sent back to back, until the last one is decoded at the receiver."""
        kind = KINDS["layer_pair" if layer else "raw_pair"]
        t0 = time.monotonic_ns()
        for i in range(len(pairs)):
            if layer:
                self.runtime.publish(RGB, pairs[i][0])
                self.runtime.publish(DEPTH, pairs[i][1])
            else:
                self.raw[RGB].put(raw[i][0])
                self.raw[DEPTH].put(raw[i][1])
        last = 0
        for _ in pairs:
            last = self._wait_ack(kind)
        return len(pairs) / ((last - t0) * 1e-9)

    def close(self) -> None:
        self._sub.undeclare()


def _stats_ms(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "n": len(xs)}


def bench_transport_messages(quick: bool = False, seed: int = 0) -> dict[str, Any]:
    """(a) RGB-D pair latency and throughput, (b) Twist latency: our layer vs raw zenoh."""
    import zenoh

    from runtime.launcher import free_tcp_port

    n_pair, n_twist, n_tput, block = (30, 100, 20, 5) if quick else (100, 400, 60, 10)
    rng = np.random.default_rng(seed)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = zenoh.open(zenoh_config(mode="router", listen=[endpoint], shm_optimization_bytes=RAW_SHM_BYTES))
    procs = [_spawn_worker("receiver", "--connect", endpoint)]
    sender = None
    sender_session = zenoh.open(
        zenoh_config(mode="client", connect=[endpoint], shm_optimization_bytes=RAW_SHM_BYTES)
    )
    try:
        _wait_liveliness(sender_session, READY_KEY, 1, 60.0)
        sender = _TransportSender(sender_session)
        # Distinct random frames (no compression or caching can help), serialized once for raw.
        frames = [_frame_pair(rng, float(i)) for i in range(max(n_pair, n_tput) // 2 + 1)]
        raw_frames = [(msgs.serialize(a, msgs.IMAGE), msgs.serialize(b, msgs.IMAGE)) for a, b in frames]
        twist = msgs.twist(0.3, -0.2)
        raw_twist = msgs.serialize(twist, msgs.TWIST)
        for layer in (True, False):  # warm-up: connections, routes, first-call costs
            for i in range(3):
                sender.latency_pair(layer, frames[i], raw_frames[i])
                sender.latency_twist(layer, twist, raw_twist)
        lat: dict[str, list[float]] = {"layer_pair": [], "raw_pair": [], "layer_twist": [], "raw_twist": []}
        for start in range(0, n_pair, block):
            for layer in (True, False):
                for i in range(start, min(n_pair, start + block)):
                    j = i % len(frames)
                    lat["layer_pair" if layer else "raw_pair"].append(
                        sender.latency_pair(layer, frames[j], raw_frames[j])
                    )
        for start in range(0, n_twist, block * 4):
            for layer in (True, False):
                for _ in range(start, min(n_twist, start + block * 4)):
                    lat["layer_twist" if layer else "raw_twist"].append(
                        sender.latency_twist(layer, twist, raw_twist)
                    )
        tput: dict[str, list[float]] = {"layer": [], "raw": []}
        per = max(5, n_tput // 4)
        for _ in range(max(1, n_tput // per)):
            for layer in (True, False):
                idx = [i % len(frames) for i in range(per)]
                tput["layer" if layer else "raw"].append(
                    sender.throughput_pairs(layer, [frames[i] for i in idx], [raw_frames[i] for i in idx])
                )
        sender_session.put("bench_ctl/stop", b"")
    finally:
        if sender is not None:
            sender.close()
        _stop_procs(procs)
        sender_session.close()
        router.close()
    pair_bytes = len(raw_frames[0][0]) + len(raw_frames[0][1])
    s = {k: _stats_ms(v) for k, v in lat.items()}
    tl, tr = statistics.median(tput["layer"]), statistics.median(tput["raw"])
    pr = s["layer_pair"]["median_ms"] / s["raw_pair"]["median_ms"]
    tw = s["layer_twist"]["median_ms"] / s["raw_twist"]["median_ms"]
    g_pair, g_tw = GOALS["pair_latency_ratio"], GOALS["twist_latency_ratio"]
    figures = [
        figure(
            "rgbd_pair_latency_median",
            s["layer_pair"]["median_ms"],
            "ms",
            s["raw_pair"]["median_ms"],
            "raw zenoh put/subscribe, same bytes",
            goal=f"ratio <= {g_pair}",
            met=pr <= g_pair,
        ),
        figure(
            "rgbd_pair_latency_p90",
            s["layer_pair"]["p90_ms"],
            "ms",
            s["raw_pair"]["p90_ms"],
            "raw zenoh put/subscribe, same bytes",
        ),
        figure("rgbd_pair_throughput", tl, "pairs/s", tr, "raw zenoh put/subscribe, same bytes"),
        figure(
            "twist_latency_median",
            s["layer_twist"]["median_ms"],
            "ms",
            s["raw_twist"]["median_ms"],
            "raw zenoh put/subscribe, same bytes",
            goal=f"ratio <= {g_tw}",
            met=tw <= g_tw,
        ),
        figure(
            "twist_latency_p90",
            s["layer_twist"]["p90_ms"],
            "ms",
            s["raw_twist"]["p90_ms"],
            "raw zenoh put/subscribe, same bytes",
        ),
    ]
    detail = {
        "pair_bytes": pair_bytes,
        "twist_bytes": len(raw_twist),
        "latency": s,
        "throughput_pairs_per_s": {"layer": tput["layer"], "raw": tput["raw"]},
        "throughput_MB_per_s": {"layer": tl * pair_bytes / 1e6, "raw": tr * pair_bytes / 1e6},
        "settings": "lockstep QoS (BLOCK, express) on both; router in the bench process, sender and "
        "receiver are client sessions (sender in the bench process, receiver a worker process)",
    }
    return {"figures": figures, "detail": detail}


# ---------------------------------------------------------------------------------------------
# transport (c): lockstep tick rate vs raw ping-pong
# ---------------------------------------------------------------------------------------------


def _worker_pong(connect: str, ident: str, hop: bool = False) -> int:
    """Raw responder: answers every ping with its id + round, from the subscriber callback or,
    with ``hop``, from the main thread after a queue hand-off (as ``bridge.process`` does)."""
    import zenoh

    session = zenoh.open(zenoh_config(mode="client", connect=[connect]))
    pub = session.declare_publisher(PONG_KEY, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    me = ident.encode()
    handoff: queue.SimpleQueue = queue.SimpleQueue()

    def on_ping(sample) -> None:
        if hop:
            handoff.put(sample.payload.to_bytes())
        else:
            pub.put(sample.payload.to_bytes() + me)

    stop = threading.Event()
    subs = [
        session.declare_subscriber(PING_KEY, on_ping),
        session.declare_subscriber("bench_ctl/stop", lambda s: stop.set()),
    ]
    token = session.liveliness().declare_token(f"bench_ping/ready/{ident}")
    if hop:
        while not stop.is_set():
            try:
                pub.put(handoff.get(timeout=0.1) + me)
            except queue.Empty:
                continue
    stop.wait(300.0)
    token.undeclare()
    for s in subs:
        s.undeclare()
    session.close()
    return 0


def _worker_ping(connect: str, n: int, rounds: int, report: str) -> int:
    """Raw master: publish 8 bytes, wait for all ``n`` answers, repeat; JSON summary to ``report``."""
    import zenoh

    session = zenoh.open(zenoh_config(mode="client", connect=[connect]))
    cond = threading.Condition()
    got: dict[int, int] = {}

    def on_pong(sample) -> None:
        r = struct.unpack_from("<Q", sample.payload.to_bytes())[0]
        with cond:
            got[r] = got.get(r, 0) + 1
            if got[r] >= n:
                cond.notify_all()

    sub = session.declare_subscriber(PONG_KEY, on_pong)
    pub = session.declare_publisher(PING_KEY, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    _wait_liveliness(session, "bench_ping/ready/*", n, 60.0)
    warm = max(10, rounds // 20)
    t0 = cpu0 = 0.0
    for r in range(warm + rounds):
        if r == warm:
            t0, cpu0 = time.perf_counter(), time.process_time()
        pub.put(struct.pack("<Q", r))
        with cond:
            if not cond.wait_for(lambda r=r: got.get(r, 0) >= n, timeout=10.0):
                raise TimeoutError(f"ping round {r}: only {got.get(r, 0)}/{n} answers")
            got.pop(r, None)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    Path(report).write_text(
        json.dumps({"rounds": rounds, "wall_s": wall, "rounds_per_s": rounds / wall, "cpu_s": cpu})
    )
    sub.undeclare()
    session.close()
    return 0


def _raw_pingpong(
    router_session, ep: str, participants: int, rounds: int, hop: bool, tmp: Path
) -> dict[str, Any]:
    """Rounds/s of the raw ping-pong, and the CPU it costs: the pinger's over its timed rounds,
    the responders' and the router's (this process) over the pinger's whole life (warm-up
    rounds included, so a slight over-estimate)."""
    report = tmp / f"ping_{'hop' if hop else 'cb'}.json"
    extra = ["--hop"] if hop else []
    pongs = [_spawn_worker("pong", "--connect", ep, "--id", f"p{i}", *extra) for i in range(participants)]
    try:
        _wait_liveliness(router_session, "bench_ping/ready/*", participants, 60.0)
        cpu = _cpu_while(
            [p.pid for p in pongs],
            lambda: _spawn_worker(
                "ping",
                "--connect",
                ep,
                "--n",
                str(participants),
                "--rounds",
                str(rounds),
                "--report",
                str(report),
            ),
            180.0,
            "raw ping-pong worker",
        )
    finally:
        for p in pongs:
            p.terminate()
        _stop_procs(pongs)
    out = json.loads(report.read_text())
    out["cpu_s"] = _cpu_split(out.pop("cpu_s"), *cpu, "pinger", "responders")
    return out


def _cpu_while(
    pids: list[int], spawn: Callable[[], subprocess.Popen], timeout_s: float, what: str
) -> tuple[list[float | None], list[float | None], float]:
    """Run ``spawn()`` to a clean exit; the CPU of ``pids`` before and after, and this process's
    (the router's) CPU over that time."""
    before, own0 = [_proc_cpu_s(pid) for pid in pids], _own_cpu_s()
    proc = spawn()
    try:
        if proc.wait(timeout=timeout_s) != 0:
            raise RuntimeError(f"bench: {what} failed")
    finally:
        _stop_procs([proc])
    return before, [_proc_cpu_s(pid) for pid in pids], _own_cpu_s() - own0


def _cpu_split(
    master_s: float,
    before: list[float | None],
    after: list[float | None],
    router_s: float,
    master: str,
    parts: str,
) -> dict[str, Any] | None:
    """CPU seconds by process role; None where /proc cannot be read."""
    if any(v is None for v in (*before, *after)):
        return None
    each = [b - a for a, b in zip(before, after, strict=True)]  # type: ignore[operator]
    return {master: master_s, parts: sum(each), f"{parts}_each": each, "router": router_s}


def bench_lockstep(quick: bool = False, participants: int = 5) -> dict[str, Any]:
    """Lockstep ticks/s with ``participants`` no-op processes vs a raw ping-pong round with as many."""
    from runtime.launcher import Launcher, NodeSpec

    ticks = 600 if quick else 3000
    names = [f"noop{i}" for i in range(participants)]
    specs = [NodeSpec(name=n, node="bridge.demo_nodes:DemoNoop", params={"name": n}) for n in names]
    tmp = Path(tempfile.mkdtemp(prefix="cosim_bench_"))
    with Launcher(specs, echo_logs=False) as launcher:
        launcher.wait_alive(60)
        ep = launcher.endpoint
        # Raw floors first, on the same router: answers from the callback, and after a hand-off
        # to the main thread (the thread structure of bridge.process, without our messages).
        raw = _raw_pingpong(launcher.session, ep, participants, ticks, hop=False, tmp=tmp)
        raw_hop = _raw_pingpong(launcher.session, ep, participants, ticks, hop=True, tmp=tmp)
        launcher.session.put("bench_ctl/stop", b"")
        master_cmd = [
            sys.executable,
            "-m",
            "runtime.clock",
            "--master",
            "bridge.demo_nodes:DemoNoop",
            "--params",
            json.dumps({"name": "master"}),
            "--participants",
            ",".join(names),
            "--ticks",
            str(ticks),
            "--dt",
            "0.001",
            "--connect",
            ep,
            "--report",
            str(tmp / "lockstep.json"),
        ]
        cpu = _cpu_while(
            [launcher.pids()[n] for n in names],
            lambda: subprocess.Popen(
                master_cmd, stdin=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
            ),
            300.0,
            "lockstep master",
        )
    ours = json.loads((tmp / "lockstep.json").read_text())
    ours["cpu_s"] = _cpu_split(ours.pop("cpu_s"), *cpu, "master", "participants")
    tps, rps = ours["ticks_per_s"], raw["rounds_per_s"]
    goal = GOALS["lockstep_ticks_per_s"]
    figures = [
        figure(
            "lockstep_ticks_per_s",
            tps,
            "ticks/s",
            rps,
            f"raw zenoh ping-pong, 1 -> {participants} -> 1",
            goal=f">= {goal:.0f}",
            met=tps >= goal,
        ),
        figure(
            "barrier_ms_per_tick",
            1e3 / tps,
            "ms",
            1e3 / rps,
            "raw ping-pong round",
            goal="<= 1.0",
            met=1e3 / tps <= 1.0,
        ),
        *_cpu_figures(ours, raw, participants),
        figure(
            "lockstep_ticks_per_s_vs_handoff",
            tps,
            "ticks/s",
            raw_hop["rounds_per_s"],
            "raw ping-pong, responders answer from their main thread after a queue hand-off",
        ),
    ]
    return {
        "figures": figures,
        "detail": {
            "participants": participants,
            "ticks": ours["ticks"],
            "missed": ours.get("missed", {}),
            "lockstep": ours,
            "raw": raw,
            "raw_handoff": raw_hop,
            "note": "master and participants are no-ops: a tick is barrier only",
        },
    }


def _cpu_figures(ours: dict[str, Any], raw: dict[str, Any], participants: int) -> list[dict[str, Any]]:
    """CPU a tick costs all processes together, vs a raw round: on a box with fewer cores than
    processes this, divided by the cores, is a floor under the wall time of a tick."""
    if not ours.get("cpu_s") or not raw.get("cpu_s"):
        return []
    cores = os.cpu_count() or 1

    def total_ms(r: dict[str, Any], n: int, a: str, b: str) -> float:
        c = r["cpu_s"]
        return 1e3 * (c[a] + c[b] + c["router"]) / n

    ours_ms = total_ms(ours, ours["ticks"], "master", "participants")
    raw_ms = total_ms(raw, raw["rounds"], "pinger", "responders")
    return [
        figure(
            "lockstep_cpu_ms_per_tick",
            ours_ms,
            "ms",
            raw_ms,
            f"raw ping-pong round, CPU of all {participants + 2} processes (router included)",
        ),
        figure(
            "lockstep_cpu_floor_ms_per_tick",
            ours_ms / cores,
            "ms",
            1e3 / ours["ticks_per_s"],
            f"measured wall ms a tick ({cores} cores: CPU / cores is the least a tick can take)",
        ),
    ]


def section(quick: bool = False) -> dict[str, Any]:
    """The transport section: message pairs and twists, then the lockstep tick rate."""
    a = bench_transport_messages(quick)
    c = bench_lockstep(quick)
    return {
        "figures": a["figures"] + c["figures"],
        "detail": {"messages": a["detail"], "lockstep": c["detail"]},
    }


def _worker_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m cosim.bench.transport _worker")
    p.add_argument("role", choices=["receiver", "pong", "ping"])
    p.add_argument("--connect", required=True)
    p.add_argument("--id", default="p0")
    p.add_argument("--n", type=int, default=5)
    p.add_argument("--rounds", type=int, default=1000)
    p.add_argument("--report", default="")
    p.add_argument("--hop", action="store_true")
    a = p.parse_args(argv)
    logging.basicConfig(level="WARNING", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    from bridge.malloc import tune_malloc

    tune_malloc()  # as every node process does, so the receiver measures what a node sees
    if a.role == "receiver":
        return _worker_receiver(a.connect)
    if a.role == "pong":
        return _worker_pong(a.connect, a.id, a.hop)
    return _worker_ping(a.connect, a.n, a.rounds, a.report)


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[2:] if sys.argv[1:2] == ["_worker"] else sys.argv[1:]))
