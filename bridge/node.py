"""Node runtime: one small class per box, run over Zenoh or on the in-memory bus.

A :class:`Node` declares its inputs, outputs and step period and implements
:meth:`Node.step`. A :class:`NodeRuntime` connects it to a transport, decodes and
validates what arrives (rejects are counted per key and logged once per reason), and
decides what the node may *see* when it steps.

Lockstep visibility (what makes a multi-process run a function of scenario and seed):
every message carries a visibility tag. The master (the world) handles tick k first and
tags its outputs k; every participant then handles tick k and tags what it publishes
k+1. A runtime handling tick k waits until it holds every message tagged k on its inputs
(the Tick message says how many were published per key), shows the node exactly the
messages tagged <= k, and keeps faster peers' k+1 messages hidden until the next tick.
The in-memory executor runs the same runtimes sequentially, so both give identical
message logs.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import defaultdict, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from bridge import messages as msgs
from bridge.link import LinkFault, LinkShaper
from bridge.transport import NO_TAG, QOS, Transport, resolve_key

log = logging.getLogger(__name__)

#: Realtime: a message stamped further than this ahead of the receiver's clock is rejected (counted
#: as ``stamp from the future``). Such a stamp is a clock that is not synchronised (an unsynchronised
#: LiDAR, a host whose chrony lost track); trusted, it would keep a stale message "fresh" for as long
#: as the offset lasts, or reorder an EKF's inputs. Lockstep is exempt: sim time is exact there and
#: the world stamps the state after its physics step, one tick ahead.
FUTURE_TOLERANCE_S = 0.25


@dataclass(frozen=True)
class Input:
    name: str
    msgtype: str
    staleness_s: float = math.inf
    queue_size: int = 16


@dataclass(frozen=True)
class Output:
    name: str
    msgtype: str
    qos: str = "reliable"


class Node:
    """Base class: set ``name``, ``period_s``, ``inputs``, ``outputs``; implement ``step``."""

    name: ClassVar[str] = "node"
    period_s: float = 0.0
    inputs: ClassVar[list[Input]] = []
    outputs: ClassVar[list[Output]] = []

    def start(self, io: NodeIO) -> None:  # noqa: B027 - optional hook
        """Called once before the first step."""

    def step(self, io: NodeIO) -> None:
        raise NotImplementedError

    def stop(self, io: NodeIO) -> None:  # noqa: B027 - optional hook
        """Called on every exit path (shutdown, SIGTERM, error): leave the robot safe."""

    def timings(self) -> dict[str, float]:
        """Wall seconds spent in named parts of ``step`` so far (profiling); none by default."""
        return {}


@dataclass
class KeyStats:
    received: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: defaultdict(int))


class NodeIO:
    """What a node sees: time, its inputs, its publishers, a seeded generator, a logger."""

    def __init__(self, runtime: NodeRuntime, rng: np.random.Generator, logger: logging.Logger):
        self._rt = runtime
        self.rng = rng
        self.log = logger
        self.now: float = 0.0
        self.tick: int = 0

    def latest(self, name: str) -> Any | None:
        """Newest visible message on ``name``, or None if absent or older than its staleness limit."""
        return self._rt.latest(name)

    def latest_with_time(self, name: str) -> tuple[Any, float] | None:
        return self._rt.latest_with_time(name)

    def take(self, name: str) -> list[Any]:
        """Every visible message on ``name`` since the last take, oldest first."""
        return self._rt.take(name)

    def publish(self, name: str, msg: Any) -> None:
        self._rt.publish(name, msg)

    def stats(self) -> dict[str, KeyStats]:
        return self._rt.stats


def message_time(msg: Any) -> float | None:
    hdr = getattr(msg, "header", None)
    if hdr is not None:
        return msgs.stamp_s(hdr)
    clk = getattr(msg, "clock", None)
    return msgs.stamp_s(clk) if clk is not None else None


class NodeRuntime:
    def __init__(
        self,
        node: Node,
        transport: Transport,
        *,
        namespace: str = "scout",
        seed: int = 0,
        lockstep: bool = True,
        link_faults: Iterable[LinkFault] = (),
        wait_timeout_s: float = 10.0,
        future_tolerance_s: float = FUTURE_TOLERANCE_S,
        remap: dict[str, str] | None = None,
    ):
        self.node = node
        # ROS-style remapping of this node's topic names (``cmd_vel`` -> ``/cmd_vel`` for a driver
        # that listens on the absolute name); the node itself keeps using its own names.
        self.remap = dict(remap or {})
        declared = {i.name for i in node.inputs} | {o.name for o in node.outputs}
        unknown = sorted(set(self.remap) - declared)
        if unknown:
            raise ValueError(
                f"node {node.name!r}: remap of unknown topics {unknown}; its topics: {sorted(declared)}"
            )
        self.future_tolerance_s = float(future_tolerance_s)
        self.transport = transport
        self.namespace = namespace
        self.lockstep = lockstep
        self.wait_timeout_s = wait_timeout_s
        self.log = logging.getLogger(f"node.{node.name}")
        node_seed = np.random.SeedSequence([seed, *node.name.encode()])
        self.io = NodeIO(self, np.random.default_rng(node_seed), self.log)
        self._cond = threading.Condition()
        self._pending: dict[str, list[tuple[int, Any]]] = defaultdict(list)
        self._arrivals: dict[tuple[str, int], int] = defaultdict(int)
        self._visible: dict[str, deque] = {}
        self._latest: dict[str, tuple[Any, float]] = {}
        self._logged_reasons: set[tuple[str, str]] = set()
        self.stats: dict[str, KeyStats] = defaultdict(KeyStats)
        self.inputs = {i.name: i for i in node.inputs}
        self.outputs = {o.name: o for o in node.outputs}
        self.input_keys = {name: self.key(name) for name in self.inputs}
        self._key_to_input = {k: n for n, k in self.input_keys.items()}
        self.output_keys = {name: self.key(name) for name in self.outputs}
        self._puts = {}
        for name, out in self.outputs.items():
            self._puts[name] = transport.declare_publisher(self.output_keys[name], QOS[out.qos], lockstep)
        for name, inp in self.inputs.items():
            self._visible[name] = deque(maxlen=inp.queue_size)
            transport.subscribe(self.input_keys[name], self._on_raw)
        shaper_faults = [f for f in link_faults if any(f.matches(k) for k in self.output_keys.values())]
        self.shaper = (
            LinkShaper(shaper_faults, np.random.default_rng(node_seed.spawn(1)[0])) if shaper_faults else None
        )
        self.published: dict[str, int] = defaultdict(int)
        self.publish_tag = NO_TAG
        self._next_due = -math.inf
        self._started = False
        self.step_wall_s = 0.0
        self._ticks_handled = 0

    def key(self, name: str) -> str:
        return resolve_key(self.remap.get(name, name), self.namespace, self.transport.prefix)

    # --- receive side (transport threads) ---

    def _on_raw(self, key: str, payload: bytes, tag: int) -> None:
        name = self._key_to_input.get(key)
        if name is None:
            return
        inp = self.inputs[name]
        st = self.stats[key]
        try:
            msg = msgs.decode(payload, inp.msgtype)
            t = message_time(msg)
            if t is not None and not math.isfinite(t):
                raise msgs.MessageError(inp.msgtype, "non-finite stamp")
        except msgs.MessageError as err:
            msg = None
            self._count_rejection(key, st, err.reason)
        except Exception as exc:
            # decode() turns every failure into a MessageError; should one still slip through, it
            # must be a counted rejection too: escaping here would skip the arrival count below and
            # a lockstep barrier would wait for a message that already came.
            msg = None
            self._count_rejection(key, st, f"decoder error ({type(exc).__name__})", exc_info=True)
        with self._cond:
            st.received += 1
            self._arrivals[(key, tag)] += 1
            if msg is not None:
                self._pending[name].append((tag, msg))
            self._cond.notify_all()

    def _count_rejection(
        self, key: str, st: KeyStats, reason: str, exc_info: bool = False, detail: str = ""
    ) -> None:
        st.rejected[reason] += 1
        if (key, reason) not in self._logged_reasons:
            self._logged_reasons.add((key, reason))
            self.log.warning(
                "rejected message on %s: %s%s (further ones counted silently)",
                key,
                reason,
                f" ({detail})" if detail else "",
                exc_info=exc_info,
            )

    # --- what the node sees ---

    def _reveal(self, max_tag: int | None) -> None:
        with self._cond:
            for name, items in self._pending.items():
                if not items:
                    continue
                keep = []
                for tag, msg in items:
                    if max_tag is None or tag <= max_tag:
                        t = message_time(msg)
                        if max_tag is None and t is not None and t > self.io.now + self.future_tolerance_s:
                            key = self.input_keys[name]
                            self._count_rejection(
                                key,
                                self.stats[key],
                                "stamp from the future",
                                detail=f"{t - self.io.now:.3f} s ahead of this clock",
                            )
                            continue
                        self._visible[name].append(msg)
                        self._latest[name] = (msg, self.io.now if t is None else t)
                    else:
                        keep.append((tag, msg))
                self._pending[name] = keep

    def latest_with_time(self, name: str) -> tuple[Any, float] | None:
        item = self._latest.get(name)
        if item is None:
            return None
        if self.io.now - item[1] > self.inputs[name].staleness_s:
            return None
        return item

    def latest(self, name: str) -> Any | None:
        item = self.latest_with_time(name)
        return None if item is None else item[0]

    def take(self, name: str) -> list[Any]:
        q = self._visible[name]
        out = list(q)
        q.clear()
        return out

    def publish(self, name: str, msg: Any) -> None:
        if name not in self._puts:
            raise KeyError(f"node {self.node.name!r} has no output {name!r}; declared: {sorted(self._puts)}")
        payload = msgs.serialize(msg, self.outputs[name].msgtype)
        key = self.output_keys[name]
        if self.shaper is None:
            self._put(name, key, payload)
            return
        for out_payload in self.shaper.submit(key, payload, self.io.now):
            self._put(name, key, out_payload)

    def _put(self, name: str, key: str, payload: bytes) -> None:
        self._puts[name](payload, self.publish_tag)
        self.published[key] += 1

    # --- driving ---

    def _ensure_started(self) -> None:
        if not self._started:
            self._started = True
            self.node.start(self.io)

    def wait_for(self, tick: int, expected: dict[str, int], timeout_s: float | None = None) -> list[str]:
        """Block until every expected message tagged ``tick`` on our inputs has arrived.

        Returns the keys still short when the timeout expires (the caller logs them).
        """
        mine = {k: n for k, n in expected.items() if k in self._key_to_input and n > 0}
        if not mine:
            return []
        deadline = time.monotonic() + (self.wait_timeout_s if timeout_s is None else timeout_s)
        with self._cond:
            while True:
                short = [k for k, n in mine.items() if self._arrivals.get((k, tick), 0) < n]
                if not short:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    return short
                self._cond.wait(left)
            for k in mine:
                self._arrivals.pop((k, tick), None)
        return []

    def handle_tick(
        self, tick: int, now: float, expected: dict[str, int], publish_tag: int
    ) -> dict[str, int]:
        """Lockstep: wait for tick's inputs, reveal tags <= tick, step if due, return published counts."""
        # A participant that joins a running co-simulation (a restarted node) subscribed after the
        # messages its first tick counts were published: it cannot receive them, so waiting for
        # them would only stall the barrier. From its second tick on it waits as everyone does.
        joining_late = self._ticks_handled == 0 and tick > 0
        short = [] if joining_late else self.wait_for(tick, expected)
        self._ticks_handled += 1
        if short:
            self.log.error("tick %d: inputs never arrived on %s; stepping without them", tick, short)
        self.io.now = now
        self.io.tick = tick
        self._reveal(tick)
        self.published = defaultdict(int)
        self.publish_tag = publish_tag
        self._maybe_step(now)
        return dict(self.published)

    def poll_realtime(self, now: float) -> None:
        """Realtime: everything received is visible; step if due."""
        self.io.now = now
        self._reveal(None)
        self.publish_tag = NO_TAG
        self._maybe_step(now)

    def _maybe_step(self, now: float) -> None:
        self._ensure_started()
        if self.shaper is not None:
            for key, payload in self.shaper.release(now):
                name = next(n for n, k in self.output_keys.items() if k == key)
                self._put(name, key, payload)
        period = self.node.period_s
        if now + 1e-9 >= self._next_due:
            t0 = time.perf_counter()
            self.node.step(self.io)
            self.step_wall_s = time.perf_counter() - t0
            if period > 0:
                # Stay on the period grid even if a tick was late (deterministic cadence).
                if self._next_due == -math.inf:
                    self._next_due = now + period
                else:
                    self._next_due += period * max(1, math.floor((now - self._next_due) / period + 1e-9) + 1)

    def next_due(self) -> float:
        return self._next_due

    def shutdown(self) -> None:
        try:
            self.node.stop(self.io)
        except Exception:
            self.log.exception("stop() of %s failed", self.node.name)
