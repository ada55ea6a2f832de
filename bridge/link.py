"""Network faults applied in the transport layer, on the sending side, in sim time.

A :class:`LinkShaper` sits between a node's ``publish`` and the wire. Drop, duplicate,
delay (+ jitter) and reorder are decided with a seeded generator and timed in sim time,
so a lockstep run with a flaky link is still a function of scenario and seed. Shaping on
the sender keeps the lockstep message counts exact: what is counted is what was put.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from bridge.transport import key_matches


@dataclass(frozen=True)
class LinkFault:
    key: str  # key expression, e.g. "scout/cmd_vel" or "scout/camera/**"
    at_s: float = 0.0
    duration_s: float = math.inf
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0

    def matches(self, key: str) -> bool:
        # A run prefix may precede the key; match the fault's expression at the end.
        return key_matches(self.key, key) or key_matches(f"**/{self.key}", key)

    def active(self, t: float) -> bool:
        return self.at_s <= t < self.at_s + self.duration_s

    @classmethod
    def from_dict(cls, d: dict, at_s: float = 0.0, duration_s: float | None = None) -> LinkFault:
        return cls(
            key=str(d["key"]),
            at_s=float(at_s),
            duration_s=math.inf if duration_s is None else float(duration_s),
            delay_ms=float(d.get("delay_ms", 0.0)),
            jitter_ms=float(d.get("jitter_ms", 0.0)),
            drop=float(d.get("drop", 0.0)),
            duplicate=float(d.get("duplicate", 0.0)),
            reorder=float(d.get("reorder", 0.0)),
        )


class LinkShaper:
    def __init__(self, faults: list[LinkFault], rng: np.random.Generator):
        self.faults = faults
        self.rng = rng
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._held: dict[str, bytes] = {}
        self._seq = 0
        self.dropped = 0
        self.duplicated = 0
        self.delayed = 0
        self.reordered = 0

    def _fault_for(self, key: str, t: float) -> LinkFault | None:
        for f in self.faults:
            if f.active(t) and f.matches(key):
                return f
        return None

    def submit(self, key: str, payload: bytes, now: float) -> list[bytes]:
        """Payloads to put right now (possibly none); delayed ones come out of :meth:`release`."""
        f = self._fault_for(key, now)
        if f is None:
            held = self._held.pop(key, None)
            return [payload] if held is None else [payload, held]
        # Draw every random number each time so the stream does not depend on outcomes.
        u_drop, u_dup, u_reorder, u_jitter = self.rng.random(4)
        if u_drop < f.drop:
            self.dropped += 1
            return []
        copies = [payload, payload] if u_dup < f.duplicate else [payload]
        self.duplicated += len(copies) - 1
        delay = (f.delay_ms + f.jitter_ms * (2.0 * u_jitter - 1.0)) / 1000.0
        out: list[bytes] = []
        if delay > 0:
            for c in copies:
                self.delayed += 1
                heapq.heappush(self._queue, (now + delay, self._seq, key, c))
                self._seq += 1
        else:
            out = copies
        if u_reorder < f.reorder and out:
            # Hold this one back; it goes out after the next message on the key.
            prev = self._held.pop(key, None)
            self._held[key] = out.pop()
            self.reordered += 1
            if prev is not None:
                out.append(prev)
        elif out and key in self._held:
            out.append(self._held.pop(key))
        return out

    def release(self, now: float) -> list[tuple[str, bytes]]:
        out = []
        while self._queue and self._queue[0][0] <= now + 1e-9:
            _, _, key, payload = heapq.heappop(self._queue)
            out.append((key, payload))
        return out
