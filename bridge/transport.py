"""Transports: real Zenoh sessions and an in-memory bus with the same interface.

Topology (chosen and tested with three processes): the launcher holds one Zenoh session
in **router** mode listening on ``tcp/127.0.0.1:<port>``; every node process opens one
session in **client** mode connected to it, multicast scouting off. Across hosts, run
``zenohd`` (or a launcher) on one machine and point ``--connect`` at it; see docs/transport.md.
(With zenoh 1.10, peers connected to one hub with gossip off receive nothing from each
other, which is why we do not use peer mode with a hub.)

Payloads of ``SHM_MIN_BYTES`` or more (images, point clouds) are copied into a buffer of this
process's own shared-memory pool and put as SHM: local subscribers then map the buffer
instead of receiving a copy over the socket, and remote ones get the bytes as usual. (Putting
a fresh ``bytes`` object and leaving the copy into SHM to Zenoh's transport optimization costs
about 0.9 ms more per 640x480 RGB-D pair on the development box; see docs/transport.md.) That
optimization is off: it would map a second pool of its own, lazily, in every process the first
time a large put misses ours, so a process's shared memory is bounded by its own pool.

Every put carries an 8-byte attachment: the lockstep *visibility tag* (the tick from which
a receiver may see the message, see :mod:`bridge.node`). The payload itself is plain CDR,
so ROS 2 tools bridged with zenoh-bridge-ros2dds read it unchanged and ignore the tag.
"""

from __future__ import annotations

import contextlib
import json
import logging
import struct
import threading
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

from bridge.zenoh_config_file import ZenohOverlay, apply_overlay

log = logging.getLogger(__name__)

TAG = struct.Struct("<Q")
NO_TAG = 0

# A received payload is handed over as (key, payload bytes, visibility tag).
RawCallback = Callable[[str, bytes, int], None]

SHM_MIN_BYTES = 3 * 1024  # Zenoh's own threshold for its SHM transport optimization
SHM_POOL_BYTES = 32 * 1024 * 1024  # a publishing process's own pool: ~20 RGB-D pairs in flight


@dataclass(frozen=True)
class QoS:
    """Per-topic delivery settings.

    ``sensor``: high-rate data where the newest sample matters: congestion DROP, and the
    node keeps only the latest message. ``command``: small, must arrive, lowest latency:
    BLOCK + express. ``reliable``: must arrive, order matters (lockstep control, status).
    In lockstep mode every topic is made lossless (BLOCK), since a run must be a function
    of scenario and seed; DROP applies in realtime mode only.
    """

    name: str
    drop: bool
    express: bool
    latest_only: bool


QOS = {
    "sensor": QoS("sensor", drop=True, express=False, latest_only=True),
    "command": QoS("command", drop=False, express=True, latest_only=False),
    "reliable": QoS("reliable", drop=False, express=True, latest_only=False),
}


def resolve_key(name: str, namespace: str = "scout", prefix: str = "") -> str:
    """ROS 2 topic name -> Zenoh key, as zenoh-bridge-ros2dds maps it.

    ``odom`` -> ``scout/odom``; ``/sim/clock`` -> ``sim/clock``; a run prefix ``run7``
    gives ``run7/scout/odom``. (rmw_zenoh would instead use
    ``<domain>/<namespace>/<topic>/<type>/<hash>``; see docs/transport.md.)
    """
    key = name[1:] if name.startswith("/") else (f"{namespace}/{name}" if namespace else name)
    key = key.strip("/")
    return f"{prefix.strip('/')}/{key}" if prefix else key


def zenoh_config(
    mode: str = "client",
    connect: list[str] | tuple[str, ...] = (),
    listen: list[str] | tuple[str, ...] = (),
    multicast_scouting: bool = False,
    shm_optimization_bytes: int = 0,
    overlay: ZenohOverlay | None = None,
    adminspace: bool = False,
    check: bool = True,
):
    """The one place that builds a Zenoh config.

    Loopback tests and local runs: a router at ``tcp/127.0.0.1:PORT`` and clients that
    connect to it, scouting off. Multi-host: the same with the router's address. Shared memory
    is on (buffers of a publisher's own pool, :class:`ZenohTransport`, reach local subscribers
    without a copy); Zenoh's transport optimization, which copies large plain puts into a pool
    it maps on first use, is off unless ``shm_optimization_bytes`` gives that pool a size (the
    transport bench's raw-Zenoh baseline). ``overlay``
    (a ``--zenoh-config`` file, :mod:`bridge.zenoh_config_file`) is merged over all of this
    last, so a file may change anything, endpoints included. ``adminspace``: lets the session
    read its own listening locators back (:func:`listening_endpoints`, a router on port 0).
    ``check``: refuse, as :class:`bridge.exposure.ExposureError`, a plain listener or connection
    beyond loopback and multicast scouting unless allowed (``cosim_allow`` in the overlay file,
    ``COSIM_ZENOH_ALLOW``); off only to validate a file's keys on their own.
    """
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # Always set: Zenoh's default has a router listen on tcp/[::]:7447 and a peer on tcp/[::]:0,
    # every interface of the host; here nothing listens that was not asked for.
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("transport/shared_memory/enabled", "true")
    optimization = "transport/shared_memory/transport_optimization"
    conf.insert_json5(f"{optimization}/enabled", json.dumps(shm_optimization_bytes > 0))
    if shm_optimization_bytes > 0:
        conf.insert_json5(f"{optimization}/pool_size", str(int(shm_optimization_bytes)))
    if adminspace:
        conf.insert_json5("adminspace/enabled", "true")
    if overlay is not None:
        apply_overlay(conf, overlay)
    if check:
        from bridge.exposure import allowances_from_env, check_exposure

        allow = allowances_from_env() | (overlay.allow if overlay is not None else frozenset())
        check_exposure(conf, allow, str(overlay.path) if overlay is not None else f"zenoh {mode} session")
    return conf


class NoRouterError(ValueError):
    """Nothing answers at the endpoints a client session was told to connect to."""


def open_client(connect: list[str] | tuple[str, ...], what: str, overlay: ZenohOverlay | None = None):
    """A client session joined to ``connect``; :class:`NoRouterError` naming ``what`` and the
    endpoints when no router answers there (Zenoh's own error is a traceback-shaped ZError)."""
    import zenoh

    from bridge.zenoh_config_file import zenoh_reason

    conf = zenoh_config(mode="client", connect=list(connect), overlay=overlay)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        raise NoRouterError(
            f"{what}: no Zenoh router answers at {', '.join(connect)} ({zenoh_reason(err)}); start the "
            "robot's zenoh-bridge-ros2dds (or `cosim robot up`), or give the router with --connect"
        ) from None


def listening_endpoints(session, timeout_s: float = 5.0) -> list[str]:
    """The locators a session listens on, as bound (a ``:0`` port resolved), from its admin space.

    Binding port 0 and reading the port back leaves no window between choosing a free port and
    binding it, in which another run could take it. Needs ``zenoh_config(adminspace=True)``.
    """
    zid = session.info.zid()
    for reply in session.get(f"@/{zid}/router", timeout=timeout_s):
        if reply.ok is not None:
            info = json.loads(reply.ok.payload.to_string())
            return [str(loc) for loc in info.get("locators", [])]
    return []


def local_endpoint(locators: list[str]) -> str | None:
    """The locator a process on this host should connect to: a loopback one if there is one."""
    for loc in locators:
        host = loc.split("/", 1)[-1].rsplit(":", 1)[0]
        if host in ("127.0.0.1", "[::1]", "localhost"):
            return loc
    return locators[0] if locators else None


class Transport:
    """What a node runtime needs from a transport."""

    prefix: str = ""

    def declare_publisher(self, key: str, qos: QoS, lockstep: bool) -> Callable[[bytes, int], None]:
        raise NotImplementedError

    def subscribe(self, key: str, callback: RawCallback) -> None:
        raise NotImplementedError

    def liveliness_token(self, key: str) -> None:
        pass

    def close(self) -> None:
        pass


class ZenohTransport(Transport):
    """One Zenoh session per process; keys are already resolved (namespace + prefix)."""

    def __init__(self, session, prefix: str = "", shm_pool_bytes: int = SHM_POOL_BYTES):
        self.session = session
        self.prefix = prefix
        self._entities: list = []
        self.publishers: dict[str, object] = {}  # key -> zenoh.Publisher, to inspect QoS
        self.shm_pool_bytes = shm_pool_bytes
        self._shm_provider = None  # made on the first large put; None again if SHM is unusable
        self._shm_usable = shm_pool_bytes > 0
        self.shm_puts = 0
        self.shm_fallbacks = 0  # large puts sent as plain bytes (pool full or SHM unavailable)

    def _shm_buffer(self, payload: bytes):
        """``payload`` copied into a buffer of this process's SHM pool, or None to send it plain."""
        import zenoh.shm

        if self._shm_provider is None:
            try:
                self._shm_provider = zenoh.shm.ShmProvider.default_backend(self.shm_pool_bytes)
                self._alloc_policy = zenoh.shm.GarbageCollect(alt_policy=zenoh.shm.Defragment())
            except Exception as exc:  # no /dev/shm, or too small: plain puts still work
                self._shm_usable = False
                log.warning("shared memory unavailable (%s); large payloads go as plain bytes", exc)
                return None
        try:
            # Reclaim buffers the subscribers have released and retry; then defragment and retry
            # (point clouds vary in size, so free space can be there but in pieces).
            buf = self._shm_provider.alloc(len(payload), self._alloc_policy)
        except Exception:  # pool full (slow subscribers): never block a publisher on it
            self.shm_fallbacks += 1
            if self.shm_fallbacks == 1:
                log.warning("SHM pool of %d bytes full; sending plain bytes", self.shm_pool_bytes)
            return None
        buf[0 : len(payload)] = payload if isinstance(payload, bytes | bytearray) else bytes(payload)
        self.shm_puts += 1
        return buf

    @classmethod
    def open(
        cls,
        connect: list[str] | tuple[str, ...],
        prefix: str = "",
        mode: str = "client",
        overlay: ZenohOverlay | None = None,
    ):
        import zenoh

        return cls(zenoh.open(zenoh_config(mode=mode, connect=connect, overlay=overlay)), prefix)

    def declare_publisher(self, key: str, qos: QoS, lockstep: bool) -> Callable[[bytes, int], None]:
        import zenoh

        drop = qos.drop and not lockstep
        pub = self.session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK,
            # Lockstep ordering relies on one priority for all keys (per-priority FIFO queues).
            express=qos.express or lockstep,
        )
        self._entities.append(pub)
        self.publishers[key] = pub
        pack = TAG.pack

        def put(payload: bytes, tag: int) -> None:
            if len(payload) >= SHM_MIN_BYTES and self._shm_usable:
                buf = self._shm_buffer(payload)
                if buf is not None:
                    pub.put(buf, attachment=pack(tag))
                    return
            pub.put(payload, attachment=pack(tag))

        return put

    def subscribe(self, key: str, callback: RawCallback) -> None:
        unpack = TAG.unpack

        def on_sample(sample) -> None:
            att = sample.attachment
            tag = NO_TAG
            if att is not None:
                raw = att.to_bytes()
                if len(raw) == TAG.size:
                    tag = unpack(raw)[0]
            callback(str(sample.key_expr), sample.payload.to_bytes(), tag)

        self._entities.append(self.session.declare_subscriber(key, on_sample))

    def liveliness_token(self, key: str) -> None:
        self._entities.append(self.session.liveliness().declare_token(key))

    def close(self) -> None:
        for ent in reversed(self._entities):
            with contextlib.suppress(Exception):  # already gone with the session
                ent.undeclare()
        self._entities.clear()
        with contextlib.suppress(Exception):
            self.session.close()


@dataclass
class LocalBus:
    """In-memory bus: synchronous delivery in publish order, for in-process runs and tests.

    Delivery is immediate and deterministic; lockstep visibility (what a node may see at
    tick k) is enforced by the node runtime with the same tags as over Zenoh.
    """

    subscribers: dict[str, list[RawCallback]] = field(default_factory=lambda: defaultdict(list))
    lock: threading.Lock = field(default_factory=threading.Lock)
    tap: list[Callable[[str, bytes, int], None]] = field(default_factory=list)

    def transport(self, prefix: str = "") -> LocalTransport:
        return LocalTransport(self, prefix)

    _routes: dict[str, list[RawCallback]] = field(default_factory=dict)

    def subscribe(self, key: str, callback: RawCallback) -> None:
        self.subscribers[key].append(callback)
        self._routes.clear()

    def deliver(self, key: str, payload: bytes, tag: int) -> None:
        for fn in self.tap:
            fn(key, payload, tag)
        route = self._routes.get(key)
        if route is None:
            # every pattern matching the key, cached until a subscription is added (matching
            # each publish against every pattern was 7 % of an in-process episode)
            route = [
                cb for pattern, cbs in self.subscribers.items() if key_matches(pattern, key) for cb in cbs
            ]
            self._routes[key] = route
        for cb in route:
            cb(key, payload, tag)


class LocalTransport(Transport):
    def __init__(self, bus: LocalBus, prefix: str = ""):
        self.bus = bus
        self.prefix = prefix

    def declare_publisher(self, key: str, qos: QoS, lockstep: bool) -> Callable[[bytes, int], None]:
        def put(payload: bytes, tag: int) -> None:
            self.bus.deliver(key, payload, tag)

        return put

    def subscribe(self, key: str, callback: RawCallback) -> None:
        self.bus.subscribe(key, callback)


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression match for the forms we use: literal chunks, ``*`` and ``**``."""
    if pattern == key:
        return True
    p, k = pattern.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        while i < len(p):
            if p[i] == "**":
                return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
            if j >= len(k) or (p[i] != "*" and p[i] != k[j]):
                return False
            i, j = i + 1, j + 1
        return j == len(k)

    return match(0, 0)
