"""Sim time: the lockstep co-simulation master and the in-process executor.

The world owns sim time. In ``lockstep`` mode the master advances one tick only when
every registered, alive participant has acknowledged the previous one, like an FMI
master's doStep; a participant that misses its deadline is reported by name and taken
out of the barrier (it rejoins when it acknowledges again), so a hung process never
stalls a run forever. In ``realtime`` mode ticks are paced by the wall clock instead.

The same :class:`~bridge.node.NodeRuntime` objects run either over Zenoh
(:class:`ZenohBarrier`) or sequentially in one process (:class:`LocalBarrier`); the
visibility tags make both produce identical message logs.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field

from bridge import messages as msgs
from bridge.node import NodeRuntime
from bridge.process import TICK_ACK_KEY, TICK_KEY, control_key

log = logging.getLogger(__name__)


@dataclass
class TickStats:
    ticks: int = 0
    barrier_wall_s: float = 0.0
    missed: dict[str, int] = field(default_factory=lambda: defaultdict(int))


@contextlib.contextmanager
def timed(step_times: dict[str, float] | None, label: str) -> Iterator[None]:
    """Add the block's wall seconds to ``step_times[label]`` when profiling (``step_times`` given)."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        if step_times is not None:
            step_times[label] = step_times.get(label, 0.0) + time.perf_counter() - t0


class Barrier:
    def run_tick(self, tick: int, now: float, dt: float, expected: dict[str, int]) -> dict[str, int]:
        """Let every participant handle ``tick``; return the counts of what they published."""
        raise NotImplementedError

    def close(self) -> None:
        pass


class LocalBarrier(Barrier):
    """Participants in this process, stepped one after another in a fixed order.

    ``step_times`` (profiling): node name -> wall seconds each participant spent on its ticks.
    """

    def __init__(self, participants: list[NodeRuntime], step_times: dict[str, float] | None = None):
        self.participants = participants
        self.step_times = step_times

    def run_tick(self, tick: int, now: float, dt: float, expected: dict[str, int]) -> dict[str, int]:
        total: dict[str, int] = defaultdict(int)
        for rt in self.participants:
            with timed(self.step_times, rt.node.name):
                counts = rt.handle_tick(tick, now, expected, tick + 1)
            for k, n in counts.items():
                total[k] += n
        return dict(total)


class ZenohBarrier(Barrier):
    """Publishes Tick on ``sim/tick`` and collects TickAck from ``sim/tick_ack``."""

    def __init__(
        self, session, prefix: str, participants: list[str], deadline_s: float = 5.0, on_missed=None
    ):
        self.session = session
        self.prefix = prefix
        self.registered = list(participants)
        self.deadline_s = deadline_s
        self.on_missed = on_missed
        self.alive: set[str] = set()
        self.excluded: set[str] = set()
        self.stats = TickStats()
        self._cond = threading.Condition()
        self._acks: dict[int, dict[str, object]] = defaultdict(dict)
        self._waiting_tick = -1
        import zenoh

        self._tick_pub = session.declare_publisher(
            control_key(TICK_KEY, prefix), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._subs = [
            session.declare_subscriber(control_key(TICK_ACK_KEY, prefix), self._on_ack),
            session.liveliness().declare_subscriber(
                control_key("/_cosim/alive/*", prefix), self._on_alive, history=True
            ),
        ]

    def _on_alive(self, sample) -> None:
        import zenoh

        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)
                log.warning("participant %s left (liveliness lost)", name)
            self._cond.notify_all()

    def _on_ack(self, sample) -> None:
        try:
            ack = msgs.decode_tick_ack(sample.payload.to_bytes())
        except msgs.MessageError as err:
            log.error("bad tick ack: %s", err)
            return
        with self._cond:
            got = self._acks[ack.tick]
            got[ack.node] = ack
            if ack.node in self.excluded:
                self.excluded.discard(ack.node)
                log.info("participant %s is back in the barrier", ack.node)
            # Wake the master once per tick, when the last expected ack is in (each wake-up is
            # a thread switch on a busy core); liveliness changes notify on their own.
            if ack.tick != self._waiting_tick or not self._waiting_for(got):
                self._cond.notify_all()

    def _waiting_for(self, got: dict[str, object]) -> list[str]:
        """Registered participants, alive and not excluded, whose ack is not in ``got``."""
        return [p for p in self.registered if p in self.alive and p not in self.excluded and p not in got]

    def wait_alive(self, timeout_s: float, names: list[str] | None = None) -> list[str]:
        """Wait until ``names`` (default: every registered participant) hold their liveliness
        token, at most ``timeout_s`` wall seconds; returns those still missing."""
        deadline = time.monotonic() + timeout_s
        wanted = self.registered if names is None else list(names)
        with self._cond:
            while True:
                missing = [p for p in wanted if p not in self.alive]
                if not missing or time.monotonic() > deadline:
                    return missing
                self._cond.wait(0.05)

    def run_tick(self, tick: int, now: float, dt: float, expected: dict[str, int]) -> dict[str, int]:
        t0 = time.perf_counter()
        payload = msgs.encode_tick(tick, now, dt, expected)
        with self._cond:
            self._waiting_tick = tick
        self._tick_pub.put(payload)
        deadline = time.monotonic() + self.deadline_s
        with self._cond:
            while True:
                waiting = self._waiting_for(self._acks[tick])
                if not waiting:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    for p in waiting:
                        self.excluded.add(p)
                        self.stats.missed[p] += 1
                        log.error(
                            "participant %s missed the deadline of tick %d (%.1f s)", p, tick, self.deadline_s
                        )
                        if self.on_missed:
                            self.on_missed(p, tick)
                    break
                self._cond.wait(left)
            acks = self._acks.pop(tick, {})
            for old in [k for k in self._acks if k < tick]:
                self._acks.pop(old)
        total: dict[str, int] = defaultdict(int)
        for ack in acks.values():
            for k, n in ack.counts.items():
                total[k] += n
        self.stats.ticks += 1
        self.stats.barrier_wall_s += time.perf_counter() - t0
        return dict(total)

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()


class LockstepMaster:
    """Drives the master runtime (the world) and a barrier of participants, tick by tick."""

    def __init__(
        self,
        master: NodeRuntime,
        barrier: Barrier,
        dt: float,
        realtime: bool = False,
        step_times: dict[str, float] | None = None,
    ):
        self.master = master
        self.step_times = step_times  # profiling: the master's node name -> wall s on its ticks
        self.barrier = barrier
        self.dt = dt
        self.realtime = realtime
        self.tick_index = 0
        self.now = 0.0
        self._expected_for_master: dict[str, int] = {}
        self._wall_start: float | None = None
        self._sim_start = 0.0

    def step(self) -> None:
        k = self.tick_index
        now = self.now
        if self.realtime:
            if self._wall_start is None:
                self._wall_start, self._sim_start = time.monotonic(), now
            lag = (now - self._sim_start) - (time.monotonic() - self._wall_start)
            if lag > 0:
                time.sleep(lag)
        with timed(self.step_times, self.master.node.name):
            own = self.master.handle_tick(k, now, self._expected_for_master, k)
        expected = dict(self._expected_for_master)
        for key, n in own.items():
            expected[key] = expected.get(key, 0) + n
        self._expected_for_master = self.barrier.run_tick(k, now, self.dt, expected)
        self.tick_index += 1
        # Integer tick count times dt keeps sim time free of accumulated rounding.
        self.now = round(self.tick_index * self.dt, 9)


class ParticipantsMissing(RuntimeError):
    pass


@contextlib.contextmanager
def master_process(
    node,
    *,
    connect,
    prefix: str,
    participants: list[str],
    dt: float,
    deadline_s: float,
    namespace: str,
    seed: int,
    lockstep: bool = True,
    realtime: bool = False,
    alive_timeout_s: float = 60.0,
    overlay=None,
):
    """The Zenoh side of a master process: session, runtime, barrier, presence, cleanup on every exit.

    Yields ``(master, stop)``; raises :class:`ParticipantsMissing` naming who never came up.
    ``overlay``: the process's ``--zenoh-config`` file (:class:`bridge.zenoh_config_file.ZenohOverlay`).
    """
    from bridge.process import ProcessPresence, StopFlag
    from bridge.transport import ZenohTransport

    stop = StopFlag()
    stop.install_signal_handlers()
    transport = ZenohTransport.open(connect, prefix=prefix, overlay=overlay)
    runtime = NodeRuntime(node, transport, namespace=namespace, seed=seed, lockstep=lockstep)
    barrier = ZenohBarrier(transport.session, prefix, participants, deadline_s=deadline_s)
    presence = ProcessPresence(transport, node.name)
    try:
        missing = barrier.wait_alive(alive_timeout_s)
        if missing:
            raise ParticipantsMissing(f"participants never came up: {missing}")
        yield LockstepMaster(runtime, barrier, dt, realtime=realtime), stop
    finally:
        runtime.shutdown()
        barrier.close()
        presence.close()
        transport.close()


def run_master_process(argv: list[str] | None = None) -> int:
    """A bare master over Zenoh for tests and benchmarks: ``python -m runtime.clock --master ...``."""
    import argparse
    import json
    import sys

    from bridge.malloc import tune_malloc

    tune_malloc()
    from bridge.process import load_node_class
    from bridge.zenoh_config_file import ZENOH_CONFIG_HELP, ZenohConfigError, overlay_from_arg

    parser = argparse.ArgumentParser(description="Lockstep master running a demo/master node over Zenoh.")
    parser.add_argument("--master", required=True, help="package.module:ClassName of the master node")
    parser.add_argument("--params", default="{}")
    parser.add_argument("--participants", default="", help="comma-separated node names")
    parser.add_argument("--ticks", type=int, default=100)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--deadline-s", type=float, default=5.0)
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--prefix", default="")
    parser.add_argument("--namespace", default="scout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report", default="", help="write a JSON summary here")
    parser.add_argument("--zenoh-config", metavar="FILE", default=None, help=ZENOH_CONFIG_HELP)
    args = parser.parse_args(argv)
    logging.basicConfig(level="INFO", format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        overlay = overlay_from_arg(args.zenoh_config, args.connect)
    except ZenohConfigError as err:
        log.error("--zenoh-config %s", err)
        return 2
    node = load_node_class(args.master)(**json.loads(args.params))
    participants = [p for p in args.participants.split(",") if p]
    try:
        with master_process(
            node,
            connect=args.connect,
            prefix=args.prefix,
            participants=participants,
            dt=args.dt,
            deadline_s=args.deadline_s,
            namespace=args.namespace,
            seed=args.seed,
            alive_timeout_s=30.0,
            overlay=overlay,
        ) as (master, stop):
            t0, cpu0 = time.perf_counter(), time.process_time()
            while master.tick_index < args.ticks and not stop.event.is_set():
                master.step()
            wall = time.perf_counter() - t0
            summary = {
                "ticks": master.tick_index,
                "wall_s": wall,
                "cpu_s": time.process_time() - cpu0,
                "ticks_per_s": master.tick_index / wall if wall else 0.0,
                "missed": dict(master.barrier.stats.missed),
            }
    except ParticipantsMissing as err:
        log.error("%s", err)
        return 1
    if args.report:
        with open(args.report, "w") as f:
            json.dump(summary, f)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(run_master_process())
