"""Zenoh transport between real processes on a loopback router.

One router (inside a :class:`Launcher`), node processes in client mode, and this test
process as a further client. ``DemoEcho`` node processes validate what they receive and
send back what they accepted plus their per-key rejection counts, which makes the receive
path of a real node process observable from here.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import ClassVar

import numpy as np
import pytest
import zenoh
from test_messages import sample_messages

from bridge import messages as msgs
from bridge.demo_nodes import ECHO_TYPES
from bridge.node import Input, Node, NodeRuntime, Output
from bridge.transport import QOS, LocalBus, ZenohTransport, key_matches, resolve_key, zenoh_config
from runtime.clock import LocalBarrier, LockstepMaster
from runtime.launcher import Launcher, NodeSpec

pytestmark = pytest.mark.process

WAIT_S = 20.0  # upper bound for any single wait; the happy path takes milliseconds
SHORT_OF = {msgtype: short for short, msgtype in ECHO_TYPES.items()}


class Client:
    """A Zenoh client session of the test that records everything echoed back."""

    def __init__(self, endpoint: str):
        self.session = zenoh.open(zenoh_config(mode="client", connect=[endpoint]))
        self.received: dict[str, list[bytes]] = defaultdict(list)
        self.cond = threading.Condition()
        self.subs = [
            self.session.declare_subscriber(k, self._on) for k in ("**/echo/out/**", "**/echo/stats")
        ]
        self.pubs: dict[str, zenoh.Publisher] = {}

    def _on(self, sample) -> None:
        with self.cond:
            self.received[str(sample.key_expr)].append(sample.payload.to_bytes())
            self.cond.notify_all()

    def put(self, key: str, payload: bytes) -> None:
        if key not in self.pubs:
            self.pubs[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
        self.pubs[key].put(payload)

    def wait(
        self, what: str, pred: Callable[[dict[str, list[bytes]]], bool], timeout_s: float = WAIT_S
    ) -> None:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not pred(self.received):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"timed out after {timeout_s:.0f} s waiting for {what}; got {self.summary()}"
                    )
                self.cond.wait(left)

    def summary(self) -> dict[str, int]:
        return {k: len(v) for k, v in self.received.items()}

    def stats(self, stats_key: str) -> dict:
        with self.cond:
            items = self.received.get(stats_key, [])
            return json.loads(msgs.decode(items[-1], msgs.STRING).data) if items else {}

    def wait_stats(self, stats_key: str, pred: Callable[[dict], bool]) -> dict:
        def ok(received):
            items = received.get(stats_key, [])
            return bool(items) and pred(json.loads(msgs.decode(items[-1], msgs.STRING).data))

        self.wait(f"stats on {stats_key}", ok)
        return self.stats(stats_key)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    """Router + three echo processes: (prefix '', ns scout), ('', scout2) and (run2, scout)."""
    logs = tmp_path_factory.mktemp("transport_logs")
    echo = "bridge.demo_nodes:DemoEcho"
    a = Launcher(
        [
            NodeSpec(name="echo", node=echo),
            NodeSpec(name="echo_c", node=echo, params={"name": "echo_c"}, args=["--namespace", "scout2"]),
        ],
        mode="realtime",
        echo_logs=False,
        log_dir=logs / "a",
        handle_signals=False,
    )
    a.start()
    b = Launcher(
        [NodeSpec(name="echo", node=echo)],
        prefix="run2",
        mode="realtime",
        router=a.endpoint,
        echo_logs=False,
        log_dir=logs / "b",
        handle_signals=False,
    )
    try:
        b.start()
        client = Client(a.endpoint)
        a.wait_alive(60)
        b.wait_alive(60)
        yield {"a": a, "b": b, "client": client, "logs": logs}
        assert not a.failures and not b.failures, (a.failures, b.failures)
        client.close()
    finally:
        b.shutdown()
        a.shutdown()


def test_config_has_no_multicast_scouting_and_sized_shm():
    for mode in ("client", "router", "peer"):
        conf = zenoh_config(mode=mode, connect=["tcp/127.0.0.1:7447"])
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        shm = json.loads(conf.get_json("transport/shared_memory"))
        assert shm["enabled"] is True
        rgbd_frame = 640 * 480 * 3 + 640 * 480 * 2
        assert shm["transport_optimization"]["pool_size"] >= 8 * rgbd_frame
    # Without an endpoint there is nothing to find: no discovery happens behind our back.
    with pytest.raises(zenoh.ZError, match="multicast scouting deactivated"):
        zenoh.open(zenoh_config(mode="client"))


def test_key_mapping_follows_zenoh_bridge_ros2dds():
    assert resolve_key("odom") == "scout/odom"
    assert resolve_key("camera/color/image_raw", "robot2") == "robot2/camera/color/image_raw"
    assert resolve_key("/sim/clock") == "sim/clock"
    assert resolve_key("odom", prefix="run7") == "run7/scout/odom"
    assert resolve_key("/sim/clock", prefix="run7/") == "run7/sim/clock"
    assert resolve_key("/cmd_vel", namespace="") == "cmd_vel"
    assert key_matches("scout/**", "scout/camera/color/image_raw")
    assert key_matches("**/cmd_vel", "run2/scout/cmd_vel")
    assert key_matches("scout/*/imu", "scout/livox/imu")
    assert not key_matches("scout/*", "scout/livox/imu")
    assert not key_matches("scout/odom", "run2/scout/odom")


def test_qos_maps_to_zenoh_congestion_control(net):
    t = ZenohTransport(zenoh.open(zenoh_config(mode="client", connect=[net["a"].endpoint])))
    try:
        t.declare_publisher("qos/sensor_rt", QOS["sensor"], lockstep=False)
        t.declare_publisher("qos/sensor_ls", QOS["sensor"], lockstep=True)
        t.declare_publisher("qos/command", QOS["command"], lockstep=False)
        cc = {k: p.congestion_control for k, p in t.publishers.items()}
    finally:
        t.close()
    assert cc == {
        "qos/sensor_rt": zenoh.CongestionControl.DROP,  # sensor streams drop under congestion in realtime
        "qos/sensor_ls": zenoh.CongestionControl.BLOCK,  # but a lockstep run must be lossless
        "qos/command": zenoh.CongestionControl.BLOCK,
    }


def test_large_payloads_go_through_our_shm_pool_and_fall_back_to_plain_bytes_when_it_is_full(net):
    """Images travel as SHM buffers of the publisher's pool; a full pool never blocks or loses one."""
    client: Client = net["client"]
    rng = np.random.default_rng(11)
    depth = rng.integers(0, 10000, (480, 640), dtype=np.uint16)
    frame = msgs.serialize(msgs.image_from_array(depth, 3.0, "camera_color_optical_frame"))
    small = msgs.serialize(msgs.twist(0.1, 0.2))
    sent: dict[str, list[bytes]] = {}
    for name, pool in (("roomy", 8 * len(frame)), ("tiny", len(frame) // 2)):
        t = ZenohTransport(
            zenoh.open(zenoh_config(mode="client", connect=[net["a"].endpoint])), shm_pool_bytes=pool
        )
        try:
            put = t.declare_publisher(f"scout/echo/out/shm_{name}", QOS["sensor"], lockstep=True)
            sent[name] = [frame, small, frame[::-1]]
            for raw in sent[name]:
                put(raw, 7)
            client.wait(f"shm_{name}", lambda r, n=name: len(r.get(f"scout/echo/out/shm_{n}", [])) >= 3)
        finally:
            t.close()
        assert client.received[f"scout/echo/out/shm_{name}"] == sent[name], name
        if name == "roomy":
            assert (t.shm_puts, t.shm_fallbacks) == (2, 0)  # the Twist is below SHM_MIN_BYTES
        else:
            assert (t.shm_puts, t.shm_fallbacks) == (0, 2)


def _shm_mapped_bytes() -> int:
    """Bytes of POSIX shared memory (/dev/shm segments) mapped into this process now."""
    total = 0
    with open("/proc/self/maps") as f:
        for line in f:
            if "/dev/shm/" in line:
                lo, hi = line.split()[0].split("-")
                total += int(hi, 16) - int(lo, 16)
    return total


@pytest.mark.parametrize("optimization_bytes", [0, 64 * 1024 * 1024], ids=["runtime", "zenoh_optimization"])
def test_a_put_that_misses_our_pool_maps_no_more_shared_memory(net, optimization_bytes):
    """A process's shared memory is bounded by its own pool: a put too large for it goes as plain
    bytes. With Zenoh's transport optimization on (second case, which checks the measurement)
    the same put maps a pool of about the optimization's size into the process."""
    client: Client = net["client"]
    key = f"scout/echo/out/shm_bound_{optimization_bytes}"
    rng = np.random.default_rng(12)
    frame = msgs.serialize(msgs.image_from_array(rng.integers(0, 9, (240, 320), dtype=np.uint16), 1.0, "f"))
    too_big = frame * 2
    connect = [net["a"].endpoint]
    t = ZenohTransport(
        zenoh.open(zenoh_config(mode="client", connect=connect, shm_optimization_bytes=optimization_bytes)),
        shm_pool_bytes=len(frame) * 3 // 2,
    )
    try:
        put = t.declare_publisher(key, QOS["sensor"], lockstep=True)
        put(frame, 1)  # through our pool: the pool and its bookkeeping are mapped from here on
        client.wait("the pooled frame", lambda r: len(r.get(key, [])) >= 1)
        before = _shm_mapped_bytes()
        put(too_big, 2)
        client.wait("the frame that missed the pool", lambda r: len(r.get(key, [])) >= 2)
        grown = _shm_mapped_bytes() - before
    finally:
        t.close()
    assert client.received[key] == [frame, too_big]
    assert (t.shm_puts, t.shm_fallbacks) == (1, 1)
    if optimization_bytes:
        # Zenoh sizes the pool it maps to the optimization's size, less a few pages of its own.
        assert grown > 0.9 * optimization_bytes
    else:
        assert grown <= 0  # nothing mapped for it (another session's segment may have gone meanwhile)


def test_every_message_type_crosses_a_process_hop_byte_exact(net):
    client: Client = net["client"]
    rng = np.random.default_rng(5)
    payloads: dict[str, list[bytes]] = defaultdict(list)
    for msg in sample_messages().values():
        payloads[SHORT_OF[msg.__msgtype__]].append(msgs.serialize(msg))
    # Full-size D455 frames: large payloads go through the shared-memory path.
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth = rng.integers(0, 10000, (480, 640), dtype=np.uint16)
    payloads["image"] += [
        msgs.serialize(msgs.image_from_array(a, 9.0, "camera_color_optical_frame")) for a in (rgb, depth)
    ]
    payloads["pointcloud"].append(
        msgs.serialize(msgs.pointcloud_from_array(rng.normal(size=(20000, 4)).astype(np.float32), 9.0))
    )
    assert set(payloads) == set(ECHO_TYPES)
    for short, items in payloads.items():
        for raw in items:
            client.put(f"scout/echo/in/{short}", raw)
    client.wait(
        "every echo",
        lambda r: all(len(r.get(f"scout/echo/out/{s}", [])) >= len(v) for s, v in payloads.items()),
    )
    for short, items in payloads.items():
        assert client.received[f"scout/echo/out/{short}"] == items, short


def test_malformed_and_nan_payloads_are_rejected_counted_and_the_node_keeps_going(net):
    client: Client = net["client"]
    stats_key = "scout/echo/stats"
    before = client.stats(stats_key)
    good = [msgs.serialize(msgs.twist(0.1 * i, -0.05 * i)) for i in range(1, 5)]
    nan_twist = msgs.serialize(msgs.twist(math.nan, 0.0))
    inf_twist = msgs.serialize(msgs.twist(0.0, math.inf))
    garbage = b"\x13\x37 definitely not CDR \xff\xfe"
    truncated = good[0][:20]
    img = msgs.image_from_array(np.zeros((4, 6, 3), np.uint8), 0.0, "c")
    img.height = 5  # step*height no longer matches the data
    cloud = np.ones((10, 4), np.float32)
    cloud[2, 0] = math.nan
    odom = msgs.odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    odom.pose.pose.orientation.w = math.nan
    # Bad ones interleaved with good ones: the good ones must all come through, in order.
    sequence = [
        ("twist", good[0]),
        ("twist", nan_twist),
        ("twist", garbage),
        ("twist", good[1]),
        ("twist", nan_twist),
        ("twist", inf_twist),
        ("twist", truncated),
        ("twist", good[2]),
        ("image", msgs.serialize(img)),
        ("pointcloud", msgs.serialize(msgs.pointcloud_from_array(cloud, 0.0))),
        ("odometry", msgs.serialize(odom)),
        ("image", garbage),
        ("twist", good[3]),
    ]
    with client.cond:  # counted before the first put: an echo may arrive while the rest go out
        n_before = len(client.received.get("scout/echo/out/twist", []))
    for short, raw in sequence:
        client.put(f"scout/echo/in/{short}", raw)
    client.wait(
        "the last good twist", lambda r: len(r.get("scout/echo/out/twist", [])) >= n_before + len(good)
    )
    assert client.received["scout/echo/out/twist"][n_before:] == good
    sent = defaultdict(int)
    for short, _ in sequence:
        sent[f"scout/echo/in/{short}"] += 1

    def counts_reached(st: dict) -> bool:
        return all(
            st.get(k, {}).get("received", 0) >= before.get(k, {}).get("received", 0) + n
            for k, n in sent.items()
        )

    after = client.wait_stats(stats_key, counts_reached)

    def new_rejects(key: str) -> dict[str, int]:
        old = before.get(key, {}).get("rejected", {})
        return {r: n - old.get(r, 0) for r, n in after[key]["rejected"].items() if n - old.get(r, 0)}

    assert new_rejects("scout/echo/in/twist") == {"non-finite velocity": 3, "undecodable CDR (SerdeError)": 2}
    assert new_rejects("scout/echo/in/image") == {
        "data has 72 bytes, step*height is 90": 1,
        "undecodable CDR (SerdeError)": 1,
    }
    assert new_rejects("scout/echo/in/pointcloud") == {"non-finite point coordinates": 1}
    assert new_rejects("scout/echo/in/odometry") == {"non-finite pose": 1}
    # Nothing bad was passed on: the echo of image/pointcloud/odometry got no new messages.
    node = net["a"].procs["echo"].popen
    assert node.poll() is None, "the receiving node process died"
    # Each reason is logged once per key, however often it happens.
    log_file = net["logs"] / "a" / "echo.log"
    line = "rejected message on scout/echo/in/twist: non-finite velocity"
    deadline = time.monotonic() + WAIT_S
    while line not in log_file.read_text() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert log_file.read_text().count(line) == 1


def test_two_prefixes_and_two_namespaces_share_one_router_without_crosstalk(net):
    client: Client = net["client"]
    runs = {"scout": "A", "run2/scout": "B", "scout2": "C"}  # key root -> payload tag
    start = {root: len(client.received.get(f"{root}/echo/out/string", [])) for root in runs}
    for root, tag in runs.items():
        client.put(f"{root}/echo/in/string", msgs.serialize(msgs.string(f"hello {tag}")))
    for root in runs:
        client.put(f"{root}/echo/in/string", msgs.serialize(msgs.string("end")))
    # Per-key FIFO: anything leaking across runs would arrive before the end markers.
    client.wait(
        "end markers",
        lambda r: all(len(r.get(f"{root}/echo/out/string", [])) >= start[root] + 2 for root in runs),
    )
    for root, tag in runs.items():
        got = [
            msgs.decode(b, msgs.STRING).data
            for b in client.received[f"{root}/echo/out/string"][start[root] :]
        ]
        assert got == [f"hello {tag}", "end"], root
    # The liveliness of each run is separate too: both launchers know exactly their own nodes.
    assert net["a"].alive == {"echo", "echo_c"}
    assert net["b"].alive == {"echo"}


def test_local_bus_delivers_in_order_and_by_key():
    bus = LocalBus()
    seen: list[tuple[str, bytes, int]] = []
    t = bus.transport()
    t.subscribe("scout/**", lambda k, p, tag: seen.append((k, p, tag)))
    put_odom = t.declare_publisher("scout/odom", QOS["reliable"], lockstep=True)
    put_other = t.declare_publisher("scout2/odom", QOS["reliable"], lockstep=True)
    put_odom(b"1", 3)
    put_other(b"x", 3)
    put_odom(b"2", 4)
    assert seen == [("scout/odom", b"1", 3), ("scout/odom", b"2", 4)]


class _NanThenGood(Node):
    name = "nan_source"
    outputs: ClassVar[list[Output]] = [Output("cmd_vel", msgs.TWIST, qos="command")]

    def step(self, io) -> None:
        io.publish("cmd_vel", msgs.twist(math.nan, 0.0))
        io.publish("cmd_vel", msgs.twist(0.1 * (io.tick + 1), 0.0))


class _Sink(Node):
    name = "sink"
    inputs: ClassVar[list[Input]] = [Input("cmd_vel", msgs.TWIST)]

    def __init__(self) -> None:
        self.seen: list[tuple[int, float]] = []

    def step(self, io) -> None:
        self.seen += [(io.tick, m.linear.x) for m in io.take("cmd_vel")]


def test_a_rejected_message_still_counts_as_arrived_so_lockstep_never_stalls():
    bus = LocalBus()
    sink = _Sink()
    rt = NodeRuntime(sink, bus.transport(), wait_timeout_s=5.0)
    master = LockstepMaster(NodeRuntime(_NanThenGood(), bus.transport()), LocalBarrier([rt]), dt=0.01)
    t0 = time.monotonic()
    for _ in range(3):
        master.step()
    assert time.monotonic() - t0 < 1.0  # waiting for the rejected one would take wait_timeout_s per tick
    assert sink.seen == [(0, 0.1), (1, 0.2), (2, pytest.approx(0.3))]
    st = rt.stats["scout/cmd_vel"]
    assert (st.received, dict(st.rejected)) == (6, {"non-finite velocity": 3})


def _empty_cloud_with_point_step(point_step: int):
    import dataclasses

    cloud = msgs.pointcloud_from_array(np.zeros((0, 4), np.float32), 0.0)
    return dataclasses.replace(cloud, point_step=point_step, row_step=0)


def test_any_decoder_failure_is_a_counted_rejection_and_still_an_arrival(monkeypatch):
    """A cloud of zero points with point_step 2**31 once escaped as a numpy ValueError from the
    subscriber callback: the arrival went uncounted and the lockstep barrier waited for it."""
    import bridge.node

    bus = LocalBus()
    rt = NodeRuntime(_CloudSink(), bus.transport(), wait_timeout_s=5.0)
    put = bus.transport().declare_publisher("scout/lidar/points", QOS["sensor"], lockstep=True)
    put(msgs.serialize(_empty_cloud_with_point_step(2**31)), 0)
    put(msgs.serialize(msgs.pointcloud_from_array(np.ones((3, 4), np.float32), 0.0)), 0)
    real_decode = msgs.decode

    def broken_decode(payload, msgtype):  # stands in for a decoder bug nobody found yet
        if len(payload) < 200:
            raise IndexError("decoder bug")
        return real_decode(payload, msgtype)

    monkeypatch.setattr(bridge.node.msgs, "decode", broken_decode)
    put(msgs.serialize(_empty_cloud_with_point_step(16)), 0)
    t0 = time.monotonic()
    assert rt.wait_for(0, {"scout/lidar/points": 3}) == []
    assert time.monotonic() - t0 < 1.0
    st = rt.stats["scout/lidar/points"]
    assert st.received == 3
    assert dict(st.rejected) == {
        "point_step 2147483648 beyond 1024 bytes": 1,
        "decoder error (IndexError)": 1,
    }
    rt.handle_tick(0, 0.0, {}, 1)
    assert [len(c.data) for c in rt.node.clouds] == [48]


class _CloudSink(Node):
    name = "cloud_sink"
    inputs: ClassVar[list[Input]] = [Input("lidar/points", msgs.POINTCLOUD2)]

    def __init__(self) -> None:
        self.clouds: list = []

    def step(self, io) -> None:
        self.clouds += io.take("lidar/points")
