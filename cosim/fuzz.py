"""Fuzzing of what reads untrusted bytes: message decoders (and, on request, the scenario parser).

The rule checked is the one every reader must keep: bad input is refused with the reader's own
error (:class:`bridge.messages.MessageError` for payloads, ``cosim.scenario.ScenarioError`` for
scenario files) and never escapes as any other exception. An input that does is an *escape*;
the goal is none.

Inputs are mutations of a seed corpus of valid payloads (one or more of every message type the
graph exchanges, the lockstep Tick/TickAck codecs) or, for ``--target scenario``, of the
shipped scenario files: bit flips, interesting 32-bit values over aligned fields (lengths,
sizes, steps), NaN/infinity over doubles, truncation, extension, splices of two inputs, and for
YAML insertions of tags, anchors, aliases and brackets. Everything is drawn from ``--seed``, so
a run is reproducible; the first input of each kind of escape is saved for a regression test.

Usage::

    python -m cosim.fuzz --inputs 1000000             # messages and ticks
    python -m cosim.fuzz --inputs 20000 --target all  # the scenario parser too
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import struct
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge import messages as msgs

log = logging.getLogger("cosim.fuzz")

TARGETS = ("messages", "ticks", "scenario")
DEFAULT_TARGETS = ("messages", "ticks")

# Values that sit on the edges validators must handle: zero, one, sign bit, all ones, 2**31.
INTERESTING_U32 = (0, 1, 2, 3, 4, 7, 8, 16, 255, 0x7FFF, 0xFFFF, 0x10000, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)
INTERESTING_F64 = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, 5e-324)
YAML_TOKENS = (
    "!!int ",
    "!!float ",
    "!!bool ",
    "!!binary ",
    "!!timestamp ",
    "!!set ",
    "!!python/object:os.system ",
    "!custom ",
    "&a ",
    "*a",
    "<<: ",
    "<<: *a",
    "? ",
    "[",
    "]",
    "{",
    "}",
    ": ",
    "- ",
    "\n",
    "\n  ",
    "'",
    '"',
    "~",
    ".nan",
    "-.inf",
    "2001-13-45",
    "9" * 80,
    "0x1F",
    "1_000",
    "190:20:30",
    "\t",
    "\x00",
    "\u2028",
    "policy_args: ",
    "faults:\n  - ",
    "name: ",
)


@dataclass(frozen=True)
class Seed:
    """One valid input and how it is read: ``msgtype`` names a message type, or a codec."""

    name: str
    target: str
    msgtype: str
    data: bytes


def message_seeds() -> list[Seed]:
    """Valid payloads of every message type the graph exchanges, in the layouts real senders use."""
    rng = np.random.default_rng(0)
    K = np.array([[385.2, 0.0, 321.7], [0.0, 384.9, 241.3], [0.0, 0.0, 1.0]])
    hdr = msgs.header(12.5, "base_link")
    padded = np.zeros((3, 12), np.float32)  # 32FC1 rows with 4 bytes of padding
    livox = _livox_cloud(rng)
    built = {
        "image_rgb8": msgs.image_from_array(rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), 1.25, "cam"),
        "image_16uc1": msgs.image_from_array(rng.integers(0, 65535, (6, 8), dtype=np.uint16), 1.25, "cam"),
        "image_32fc1": msgs.image_from_array(rng.random((4, 5), dtype=np.float32), 1.25, "cam"),
        "image_32fc1_padded": msgs.make(
            msgs.IMAGE,
            header=0.5,
            height=3,
            width=2,
            encoding="32FC1",
            is_bigendian=0,
            step=12,
            data=padded.view(np.uint8).reshape(-1),
        ),
        "camera_info": msgs.camera_info(1.25, "cam", 64, 48, K, [0.1, -0.05, 0.001, 0.002, 0]),
        "pointcloud2": msgs.pointcloud_from_array(rng.normal(size=(12, 4)).astype(np.float32), 2.0),
        "pointcloud2_empty": msgs.pointcloud_from_array(np.zeros((0, 4), np.float32), 2.0),
        "pointcloud2_livox": livox,
        "imu": msgs.imu(3.0, [0.01, -0.02, 0.3], [0.1, 0.2, 9.81], gyro_var=1e-5, accel_var=1e-3),
        "odometry": msgs.odometry(4.0, 1.5, -0.25, 0.7, 0.3, -0.1, pose_cov_diag=(1e-3,) * 6),
        "twist": msgs.twist(0.42, -0.3),
        "pose_stamped": msgs.pose_stamped(5.0, 1.0, 2.0, -1.2, "dock"),
        "path": msgs.path_from_arrays(6.0, np.cumsum(rng.normal(size=(5, 2)), 0), rng.uniform(-3, 3, 5)),
        "clock": msgs.clock(123.456789),
        "string": msgs.string('{"event": "planned"}'),
        "battery_state": msgs.battery_state(1.0, charging=True),
        "heartbeat": msgs.make(msgs.HEARTBEAT, node="policy", pid=42, seq=9, wall_time=1.7e9),
        "dock_command": msgs.make(msgs.DOCK_COMMAND, header=hdr, command="start", request_id=3),
        "dock_status": msgs.make(
            msgs.DOCK_STATUS,
            header=hdr,
            request_id=3,
            phase="approach",
            result_code="",
            message="tracking",
            retries=1,
            plan_request=2,
        ),
        "sim_state": msgs.make(
            msgs.SIM_STATE,
            header=hdr,
            tick=10,
            episode=2,
            qpos=rng.normal(size=9),
            mocap_pos=rng.normal(size=6),
            mocap_quat=rng.normal(size=8),
            look_keys=["light0", "headlight"],
            look_sizes=np.array([3, 2], dtype=np.uint32),
            look_values=rng.normal(size=5),
            imu_samples=rng.normal(size=14),
        ),
        "episode_control": msgs.make(
            msgs.EPISODE_CONTROL, header=hdr, command="reset", episode=4, seed=7, config_json="{}"
        ),
        "event": msgs.make(msgs.EVENT, header=hdr, source="world", kind="fault", detail_json="{}"),
    }
    seeds = [Seed(n, "messages", m.__msgtype__, msgs.serialize(m)) for n, m in built.items()]
    seeds.append(
        Seed("tick", "ticks", "tick", msgs.encode_tick(7, 0.07, 0.01, {"sim/clock": 1, "scout/odom": 2}))
    )
    seeds.append(
        Seed("tick_ack", "ticks", "tick_ack", msgs.encode_tick_ack("controller", 7, {"a/b": 1}, 0.001))
    )
    return seeds


def _livox_cloud(rng: np.random.Generator):
    """livox_ros_driver2's 26-byte points: x, y, z, intensity (float32), tag, line (uint8), timestamp."""
    pf = msgs.msg_class("sensor_msgs/msg/PointField")
    layout = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("tag", 16, 2), ("line", 17, 2)]
    fields = [pf(name=n, offset=o, datatype=t, count=1) for n, o, t in layout]
    fields.append(pf(name="timestamp", offset=18, datatype=8, count=1))
    n = 5
    rec = np.zeros(
        n, dtype=np.dtype({"names": ["xyz"], "formats": [("<f4", 4)], "offsets": [0], "itemsize": 26})
    )
    rec["xyz"] = rng.normal(size=(n, 4))
    return msgs.make(
        msgs.POINTCLOUD2,
        header=2.0,
        frame_id="livox_frame",
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=26,
        row_step=26 * n,
        data=rec.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def scenario_seeds() -> list[Seed]:
    """The shipped scenario files (valid inputs of the scenario parser)."""
    root = Path(__file__).resolve().parents[1] / "scenarios"
    files = sorted(root.rglob("*.yaml"))
    seeds = [Seed(f.name, "scenario", "scenario", f.read_bytes()) for f in files]
    seeds.append(Seed("minimal", "scenario", "scenario", b"name: minimal\n"))
    return seeds


# --- mutation -----------------------------------------------------------------------------


def mutate_bytes(data: bytes, rng: np.random.Generator, other: bytes) -> bytes:
    """One to four random edits of a binary payload (``other`` is a second input to splice in)."""
    buf = bytearray(data)
    for _ in range(int(rng.integers(1, 5))):
        op = int(rng.integers(0, 9))
        if op <= 1 and buf:  # bit flip / random byte
            i = int(rng.integers(0, len(buf)))
            buf[i] = buf[i] ^ (1 << int(rng.integers(0, 8))) if op == 0 else int(rng.integers(0, 256))
        elif op <= 3 and len(buf) >= 8:  # an interesting u32 over an aligned field (after the header)
            i = 4 + 4 * int(rng.integers(0, (len(buf) - 4) // 4))
            struct.pack_into("<I", buf, i, INTERESTING_U32[int(rng.integers(0, len(INTERESTING_U32)))])
        elif op == 4 and len(buf) >= 12:  # NaN / infinity over an aligned double
            i = 4 + 8 * int(rng.integers(0, (len(buf) - 4) // 8))
            struct.pack_into("<d", buf, i, INTERESTING_F64[int(rng.integers(0, len(INTERESTING_F64)))])
        elif op == 5 and buf:  # truncate
            del buf[int(rng.integers(0, len(buf))) :]
        elif op == 6:  # extend
            buf += bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
        elif op == 7 and other:  # splice: our head, the other input's tail
            cut_a, cut_b = int(rng.integers(0, len(buf) + 1)), int(rng.integers(0, len(other)))
            buf = buf[:cut_a] + other[cut_b:]
        elif buf:  # repeat a chunk
            i = int(rng.integers(0, len(buf)))
            j = min(len(buf), i + int(rng.integers(1, 32)))
            buf[i:i] = buf[i:j]
    return bytes(buf)


def mutate_text(data: bytes, rng: np.random.Generator, other: bytes) -> bytes:
    """One to four edits of a YAML document: token insertions, deletions, line shuffles."""
    text = data.decode("utf-8", errors="replace")
    for _ in range(int(rng.integers(1, 5))):
        op = int(rng.integers(0, 6))
        pos = int(rng.integers(0, len(text) + 1))
        if op <= 1:
            text = text[:pos] + YAML_TOKENS[int(rng.integers(0, len(YAML_TOKENS)))] + text[pos:]
        elif op == 2:
            text = text[:pos] + text[pos + int(rng.integers(1, 16)) :]
        elif op == 3:
            lines = text.splitlines(keepends=True)
            if len(lines) > 1:
                i, j = (int(x) for x in rng.integers(0, len(lines), 2))
                lines[i], lines[j] = lines[j], lines[i]
                text = "".join(lines)
        elif op == 4:
            o = other.decode("utf-8", errors="replace")
            text = text[:pos] + o[int(rng.integers(0, len(o) + 1)) :]
        else:
            text = text[:pos] + chr(int(rng.integers(0, 0x3000))) + text[pos:]
    return text.encode("utf-8", errors="replace")


# --- reading one input ------------------------------------------------------------------------


# Each reader returns whether the input was accepted, and raises only on an escape.


def read_message(data: bytes, msgtype: str) -> bool:
    """What a subscriber does: decode, then the conversion a consumer would call."""
    try:
        msg = msgs.decode(data, msgtype)
    except msgs.MessageError:
        return False
    # What validation promises consumers, checked on everything it let through.
    for stamp in msgs.stamps_of(msg):
        if stamp.nanosec >= msgs.NANOSEC_PER_SEC:
            raise AssertionError(f"a stamp with nanosec {stamp.nanosec} passed validation")
    if msgtype == msgs.IMAGE:
        pixels = msgs.image_to_array(msg)
        if pixels.dtype.kind == "f" and not np.isfinite(pixels).all():
            raise AssertionError("a non-finite pixel passed validation")
    elif msgtype == msgs.POINTCLOUD2 and not np.isfinite(msgs.pointcloud_to_array(msg)[:, :3]).all():
        raise AssertionError("a non-finite point passed validation")
    return True


def read_tick(data: bytes, codec: str) -> bool:
    try:
        (msgs.decode_tick if codec == "tick" else msgs.decode_tick_ack)(data)
    except msgs.MessageError:
        return False
    return True


def read_scenario(data: bytes, _: str) -> bool:
    from cosim.scenario import ScenarioError, parse_scenario

    try:
        parse_scenario(data.decode("utf-8", errors="replace"), "fuzz.yaml")
    except ScenarioError:
        return False
    return True


READERS: dict[str, Callable[[bytes, str], bool]] = {
    "messages": read_message,
    "ticks": read_tick,
    "scenario": read_scenario,
}


# --- the run ------------------------------------------------------------------------------------


@dataclass
class FuzzResult:
    inputs: int = 0
    accepted: int = 0  # inputs a reader took as valid (the rest were refused, as they should be)
    escapes: int = 0
    seconds: float = 0.0
    per_target: Counter = field(default_factory=Counter)
    escape_kinds: Counter = field(default_factory=Counter)
    examples: dict[str, dict] = field(default_factory=dict)

    @property
    def inputs_per_s(self) -> float:
        return self.inputs / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict:
        return {
            "inputs": self.inputs,
            "accepted": self.accepted,
            "escapes": self.escapes,
            "seconds": round(self.seconds, 3),
            "inputs_per_s": round(self.inputs_per_s, 1),
            "per_target": dict(self.per_target),
            "escape_kinds": dict(self.escape_kinds),
        }


def _escape_kind(exc: BaseException) -> str:
    """Exception type and the innermost frame inside the project: one kind per bug, not per input."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if "site-packages" not in f.filename]
    where = f"{Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else "?"
    return f"{type(exc).__name__} at {where}"


def fuzz(
    inputs: int,
    seed: int = 0,
    targets: tuple[str, ...] = DEFAULT_TARGETS,
    save_dir: Path | None = None,
    progress: bool = True,
) -> FuzzResult:
    """Feed ``inputs`` mutated inputs to the readers of ``targets``; count escapes."""
    from tqdm import tqdm

    seeds = [s for s in message_seeds() if s.target in targets]
    if "scenario" in targets:
        seeds += scenario_seeds()
    if not seeds:
        raise ValueError(f"no seed inputs for targets {targets}")
    types = sorted({s.msgtype for s in seeds if s.target == "messages"})
    rng = np.random.default_rng(seed)
    result = FuzzResult()
    t0 = time.perf_counter()
    bar = tqdm(total=inputs, unit="input", disable=not progress, smoothing=0.1)
    for n in range(inputs):
        s = seeds[int(rng.integers(0, len(seeds)))]
        other = seeds[int(rng.integers(0, len(seeds)))].data
        mutate = mutate_text if s.target == "scenario" else mutate_bytes
        data = mutate(s.data, rng, other)
        # now and then read a payload as another type: a sender that mixed up its keys
        msgtype = (
            types[int(rng.integers(0, len(types)))]
            if s.target == "messages" and rng.random() < 0.1
            else s.msgtype
        )
        result.per_target[s.target] += 1
        try:
            result.accepted += READERS[s.target](data, msgtype)
        except Exception as exc:
            result.escapes += 1
            kind = _escape_kind(exc)
            result.escape_kinds[kind] += 1
            if kind not in result.examples:
                log.error("escape %s reading %s (%s, input %d): %s", kind, s.name, msgtype, n, exc)
                result.examples[kind] = {"seed": s.name, "msgtype": msgtype, "input": n, "error": repr(exc)}
                if save_dir is not None:
                    save_dir.mkdir(parents=True, exist_ok=True)
                    (save_dir / f"escape-{len(result.examples):03d}.bin").write_bytes(data)
                    result.examples[kind]["file"] = str(save_dir / f"escape-{len(result.examples):03d}.bin")
        if n % 1000 == 999:
            bar.update(1000)
            bar.set_postfix(escapes=result.escapes)
    bar.update(inputs - bar.n)
    bar.close()
    result.inputs = inputs
    result.seconds = time.perf_counter() - t0
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cosim.fuzz",
        description="Feed mutated payloads to the message decoders (and optionally the scenario parser) "
        "and count exceptions that escape them; exit 1 if any did.",
    )
    p.add_argument("--inputs", type=int, default=100_000, help="number of inputs to try (default: 100000)")
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives the same inputs")
    p.add_argument(
        "--target",
        action="append",
        choices=(*TARGETS, "all"),
        help="what to fuzz (repeatable): messages (CDR decode + validation), ticks (lockstep codecs), "
        "scenario (the YAML scenario parser), all; default: messages and ticks",
    )
    p.add_argument(
        "--save-dir", type=Path, default=None, help="write the first input of each kind of escape here"
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in CI logs)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    if args.inputs < 1:
        print("error: --inputs must be >= 1", file=sys.stderr)
        return 2
    chosen = args.target or list(DEFAULT_TARGETS)
    targets = TARGETS if "all" in chosen else tuple(dict.fromkeys(chosen))
    log.info("fuzzing %s with %d inputs, seed %d", ", ".join(targets), args.inputs, args.seed)
    result = fuzz(args.inputs, args.seed, targets, args.save_dir, progress=not args.no_progress)
    log.info(
        "%d inputs in %.1f s (%.0f inputs/s), %d accepted, %d escapes%s",
        result.inputs,
        result.seconds,
        result.inputs_per_s,
        result.accepted,
        result.escapes,
        "".join(f"\n  {n} x {kind}" for kind, n in result.escape_kinds.most_common()),
    )
    if args.json:
        print(json.dumps(result.to_dict()))
    return 1 if result.escapes else 0


if __name__ == "__main__":
    sys.exit(main())
