"""Scenario files: the YAML format of ``docs/architecture.md``, parsed strictly and validated.

A scenario file is what users and CI hand to ``cosim run``; tools outside the repository
write them too, so a typo must never be silently ignored. Everything here therefore
follows three rules:

* unknown keys are errors (with the list of keys that are allowed there);
* every value is checked for its type and range;
* every error names the file, the line, the field path and what was expected, e.g.
  ``scenarios/x.yaml:12: faults[1].lighting.intensity: expected a number in [0, 10], got -1``.

The dataclasses below are the one place where every field, its default, its range and
its meaning are written down. :func:`format_reference` renders them as a Markdown table
(the documentation of the format is generated from the code, so they cannot drift apart).

Line numbers come from ``yaml.compose`` (node marks), not from a second parse.

Files come from outside, so reading one is bounded before any value is built: the file must
be a regular file of at most :data:`MAX_FILE_BYTES`, nesting stops at :data:`MAX_DEPTH`, the
document may hold at most :data:`MAX_VALUES` values counted with every alias expanded (so an
alias bomb is refused instead of expanding later in a run), only plain YAML types are allowed
(no dates, binary, sets or custom tags) and every scalar is converted inside the error handling.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import re
import stat
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from policies.registry import PolicyNames

log = logging.getLogger(__name__)

SCENES = ("bedroom", "living_room", "dining_room", "study", "balcony", "yard")
MODES = ("lockstep", "realtime")
KNOWN_POLICIES = PolicyNames()
"""The registered policy names (``policies/registry.py``), looked up when first used."""
#: Processes of a run's graph (``cosim/run/command.py``); a ``node`` fault kills one of them.
PROCESS_NAMES = ("world", "camera", "lidar", "policy", "controller", "recorder")

# Limits on what a scenario file may hold (documented in docs/scenario_format.md).
MAX_FILE_BYTES = 1 << 20
"""Largest scenario file read (real ones are a few kB; parsing is ~1 MB/s)."""
MAX_DEPTH = 32
"""Deepest nesting of mappings and lists (the format itself needs 4 levels)."""
MAX_VALUES = 20_000
"""Most values (scalars, mappings, lists) in one file, counted with every alias expanded."""
MAX_NAME_LENGTH = 100
"""Longest scenario name: it names a run directory and the JUnit case."""
MAX_NUMBER_CHARS = 64
"""Longest text of one number (a 5,000-digit integer is a typo or an attack, not a setting)."""
MAX_POLICY_ARGS_BYTES = 16 * 1024
"""Largest ``policy_args`` as JSON: they travel on the policy process's command line."""

# \Z, not $: "$" also matches before a trailing newline, which would then name a directory.
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*\Z")
# What bridge.transport.key_matches understands: literal chunks, "*" and "**".
_KEY_CHUNK_RE = re.compile(r"[A-Za-z0-9_\-]+\Z|\*\Z|\*\*\Z")
# A namespace prefixes every robot key and ROS topic: ROS name tokens, no wildcards.
_NAMESPACE_CHUNK_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
MAX_KEY_LENGTH = 200


class ScenarioError(ValueError):
    """A scenario file is malformed. ``str()`` is the full ``file:line: field: message`` text.

    The parts are kept as attributes so the CLI (exit status 2) and the suite (JUnit
    ``<error>``) can report them without parsing the message.
    """

    def __init__(self, source: str, line: int | None, field_path: str, message: str) -> None:
        self.source = source
        self.line = line
        self.field = field_path
        self.message = message
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {field_path or '<file>'}: {message}")


# --------------------------------------------------------------------------------------
# Field specifications: one helper so that type, range, default and doc sit together.
# --------------------------------------------------------------------------------------


def param(
    default: Any = dataclasses.MISSING,
    *,
    kind: str,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
    length: int | None = None,
    nested: type | None = None,
    optional: bool = False,
    allow_empty: bool = False,
) -> Any:
    """A dataclass field carrying its validation spec in ``metadata``.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``choice``, ``vec`` (fixed
    length list of numbers), ``range`` (``[min, max]`` or a single number), ``mapping``
    (free-form), ``nested`` (a sub-dataclass). ``optional`` allows ``null``/absent with
    ``None`` as the value. A field without a default is required.
    """
    meta = {
        "kind": kind,
        "doc": doc,
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "choices": choices,
        "length": length,
        "nested": nested,
        "optional": optional,
        "allow_empty": allow_empty,
    }
    if default is dataclasses.MISSING:
        if nested is not None:
            return field(default_factory=nested, metadata=meta)
        if optional:
            return field(default=None, metadata=meta)
        return field(metadata=meta)
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return field(default=default, metadata=meta)


def _required(f: dataclasses.Field) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


# --------------------------------------------------------------------------------------
# The format.
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Randomize:
    """Domain randomization of the scene, all drawn from the episode seed."""

    textures: bool = param(True, kind="bool", doc="randomize textures and colours")
    lighting: bool = param(True, kind="bool", doc="randomize lights (number, direction, intensity, colour)")
    clutter: int = param(0, kind="int", lo=0, hi=50, doc="number of clutter objects placed in the room")


@dataclass(frozen=True)
class WorldSpec:
    """Which scene the world builds."""

    scene: str = param("living_room", kind="choice", choices=SCENES, doc="procedural scene type")
    randomize: Randomize = param(kind="nested", nested=Randomize, doc="domain randomization")


@dataclass(frozen=True)
class StartSpec:
    """Start pose sampling, relative to the dock's mouth (see docs/internals.md, conventions).

    Each entry is ``[min, max]`` (sampled uniformly per episode) or one number (fixed).
    """

    distance_m: tuple[float, float] = param(
        (1.5, 4.0), kind="range", lo=0.0, hi=50.0, lo_open=True, doc="distance from the dock mouth"
    )
    bearing_deg: tuple[float, float] = param(
        (-60.0, 60.0),
        kind="range",
        lo=-180.0,
        hi=180.0,
        doc="robot position seen from the dock, from dock +x",
    )
    heading_deg: tuple[float, float] = param(
        (-180.0, 180.0),
        kind="range",
        lo=-180.0,
        hi=180.0,
        doc="robot yaw minus the yaw pointing it at the dock mouth",
    )


@dataclass(frozen=True)
class RobotSpec:
    """The robot: its ROS namespace and where it starts."""

    namespace: str = param(
        "scout",
        kind="str",
        doc="robot namespace, first part of every robot key: names of letters, digits and _ "
        "(not starting with a digit) joined by /",
    )
    start: StartSpec = param(kind="nested", nested=StartSpec, doc="start pose sampling")

    def _validate(self, fail: _Fail) -> None:
        problem = key_expression_problem(self.namespace, wildcards=False)
        if problem is not None:
            fail("namespace", f"expected a namespace ({problem}), got {_short(self.namespace)}")


@dataclass(frozen=True)
class CameraSpec:
    """D455 stream settings (defaults = the real default mode)."""

    width: int = param(640, kind="int", lo=32, hi=1280, doc="colour and aligned-depth width (px)")
    height: int = param(480, kind="int", lo=24, hi=800, doc="colour and aligned-depth height (px)")
    rate_hz: float = param(15.0, kind="float", lo=0.0, hi=90.0, lo_open=True, doc="frame rate in sim time")


@dataclass(frozen=True)
class LidarSpec:
    """MID-360 settings (defaults = the device's)."""

    rate_hz: float = param(10.0, kind="float", lo=0.0, hi=50.0, lo_open=True, doc="frame (sweep) rate")
    points_per_s: float = param(
        200_000.0,
        kind="float",
        lo=1_000.0,
        hi=400_000.0,
        doc="firings per second (fewer: a sparser cloud at the same pattern, cheaper to cast)",
    )


@dataclass(frozen=True)
class SensorsSpec:
    """Sensor settings of the run."""

    camera: CameraSpec = param(kind="nested", nested=CameraSpec, doc="RealSense D455")
    lidar: LidarSpec = param(kind="nested", nested=LidarSpec, doc="Livox MID-360")


IMAGE_RECORDING = ("compressed", "raw")


@dataclass(frozen=True)
class RecordSpec:
    """What the recorder writes (images compressed or raw)."""

    images: str = param(
        "compressed",
        kind="choice",
        choices=IMAGE_RECORDING,
        doc="camera images in the MCAP: compressed (colour JPEG on <topic>/compressed, depth lossless PNG"
        " on <topic>/compressedDepth, as ROS image_transport) or raw sensor_msgs/Image",
    )
    jpeg_quality: int = param(90, kind="int", lo=1, hi=100, doc="JPEG quality of compressed colour images")


@dataclass(frozen=True)
class PassCriteria:
    """When a scenario passes. The per-episode thresholds are the seed paper's."""

    success_rate_min: float = param(
        1.0, kind="float", lo=0.0, hi=1.0, doc="fraction of episodes that must dock"
    )
    final_position_error_m: float = param(
        0.05, kind="float", lo=0.0, hi=10.0, lo_open=True, doc="docked if final position error below this"
    )
    final_heading_error_deg: float = param(
        5.0, kind="float", lo=0.0, hi=180.0, lo_open=True, doc="docked if final heading error below this"
    )
    timeout_s: float = param(
        90.0, kind="float", lo=0.0, hi=3600.0, lo_open=True, doc="sim-time limit per episode"
    )


# ---- fault parameter sets -----------------------------------------


@dataclass(frozen=True)
class OdometryFault:
    """Wheel-odometry errors. Per side scale = 1 + wheel_scale_error + wheel_scale_error_<side>."""

    wheel_scale_error: float = param(0.0, kind="float", lo=-0.5, hi=0.5, doc="scale error on both sides")
    wheel_scale_error_left: float = param(0.0, kind="float", lo=-0.5, hi=0.5, doc="extra scale error, left")
    wheel_scale_error_right: float = param(0.0, kind="float", lo=-0.5, hi=0.5, doc="extra scale error, right")
    yaw_rate_bias_dps: float = param(0.0, kind="float", lo=-90.0, hi=90.0, doc="constant yaw-rate bias")
    drift_xy_m_sqrt_s: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="position random walk density")
    drift_yaw_deg_sqrt_s: float = param(0.0, kind="float", lo=0.0, hi=45.0, doc="yaw random walk density")
    slip_rate_hz: float = param(0.0, kind="float", lo=0.0, hi=10.0, doc="mean rate of slip bursts (Poisson)")
    slip_duration_s: float = param(0.3, kind="float", lo=0.0, hi=10.0, lo_open=True, doc="length of a burst")
    slip_fraction: float = param(
        0.5, kind="float", lo=0.0, hi=1.0, doc="wheel motion not realized in a burst"
    )


@dataclass(frozen=True)
class PoseDriftFault:
    """Offset between believed and true start pose, in the true start frame (x fwd, y left)."""

    x_m: float = param(0.0, kind="float", lo=-5.0, hi=5.0, doc="fixed forward offset")
    y_m: float = param(0.0, kind="float", lo=-5.0, hi=5.0, doc="fixed left offset")
    yaw_deg: float = param(0.0, kind="float", lo=-180.0, hi=180.0, doc="fixed yaw offset")
    position_std_m: float = param(
        0.0, kind="float", lo=0.0, hi=2.0, doc="random extra offset per axis (sigma)"
    )
    yaw_std_deg: float = param(0.0, kind="float", lo=0.0, hi=90.0, doc="random extra yaw offset (sigma)")


@dataclass(frozen=True)
class LightingFault:
    """Scene lighting changes (the paper's illumination and infrared-tint conditions)."""

    intensity: float = param(1.0, kind="float", lo=0.0, hi=10.0, doc="multiplier on every light's diffuse")
    color: tuple[float, ...] = param(
        (1.0, 1.0, 1.0), kind="vec", length=3, lo=0.0, hi=2.0, doc="RGB multiplier (colour cast)"
    )
    azimuth_deg: float | None = param(
        kind="float", optional=True, lo=-180.0, hi=180.0, doc="main light azimuth (null: keep)"
    )
    elevation_deg: float | None = param(
        kind="float", optional=True, lo=0.0, hi=90.0, doc="main light elevation (null: keep)"
    )
    ambient: float | None = param(
        kind="float", optional=True, lo=0.0, hi=1.0, doc="ambient level (null: keep)"
    )
    night: bool = param(False, kind="bool", doc="switch off daylight/sun, keep only weak lamps")
    flicker_hz: float = param(0.0, kind="float", lo=0.0, hi=120.0, doc="intensity flicker frequency")
    flicker_depth: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="flicker modulation depth")
    ir_tint: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="strength of the purple infrared tint")


@dataclass(frozen=True)
class CameraFault:
    """D455 colour stream imperfections, scaled or switched (the corruptors of cosim.sim.sensors)."""

    enabled: bool = param(True, kind="bool", doc="false: the colour stream stops publishing")
    noise_scale: float = param(1.0, kind="float", lo=0.0, hi=50.0, doc="multiplier on shot/read noise")
    exposure_gain: float = param(1.0, kind="float", lo=0.0, hi=20.0, doc="multiplier on exposure")
    motion_blur: float = param(1.0, kind="float", lo=0.0, hi=20.0, doc="multiplier on motion blur")
    color_cast: tuple[float, ...] = param(
        (1.0, 1.0, 1.0), kind="vec", length=3, lo=0.0, hi=2.0, doc="RGB gain applied in the sensor"
    )
    frame_drop: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="probability a frame is dropped")


@dataclass(frozen=True)
class DepthFault:
    """D455 depth stream imperfections."""

    enabled: bool = param(True, kind="bool", doc="false: the depth stream stops publishing")
    noise_scale: float = param(1.0, kind="float", lo=0.0, hi=50.0, doc="multiplier on stereo depth noise")
    dropout: float = param(
        0.0, kind="float", lo=0.0, hi=1.0, doc="fraction of pixels invalid (IR interference)"
    )
    holes: bool = param(True, kind="bool", doc="invalid bands at depth discontinuities")
    min_range_m: float | None = param(
        kind="float", optional=True, lo=0.0, hi=10.0, doc="override minimum range"
    )
    max_range_m: float | None = param(
        kind="float", optional=True, lo=0.0, hi=100.0, lo_open=True, doc="override maximum range"
    )
    frame_drop: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="probability a frame is dropped")


@dataclass(frozen=True)
class LidarFault:
    """MID-360 imperfections."""

    enabled: bool = param(True, kind="bool", doc="false: the LiDAR stops publishing")
    noise_scale: float = param(1.0, kind="float", lo=0.0, hi=50.0, doc="multiplier on range/angle noise")
    dropout: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="fraction of points lost")
    max_range_m: float | None = param(
        kind="float", optional=True, lo=0.0, hi=100.0, lo_open=True, doc="override maximum range"
    )
    frame_drop: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="probability a frame is dropped")


@dataclass(frozen=True)
class ImuFault:
    """MID-360 built-in IMU errors (extension: gyro_bias scenarios)."""

    gyro_bias_dps: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), kind="vec", length=3, lo=-90.0, hi=90.0, doc="extra gyro bias x, y, z"
    )
    accel_bias_mps2: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), kind="vec", length=3, lo=-10.0, hi=10.0, doc="extra accelerometer bias"
    )
    noise_scale: float = param(1.0, kind="float", lo=0.0, hi=50.0, doc="multiplier on noise density")


@dataclass(frozen=True)
class LinkFault:
    """Transport impairment on one key expression, between real processes."""

    key: str = param(
        kind="str",
        doc="Zenoh key expression of chunks of letters, digits, _ and - or the wildcards * and **, "
        "joined by /, e.g. scout/cmd_vel or scout/camera/**",
    )
    delay_ms: float = param(0.0, kind="float", lo=0.0, hi=10000.0, doc="added latency")
    jitter_ms: float = param(
        0.0, kind="float", lo=0.0, hi=10000.0, doc="uniform extra latency in [0, jitter]"
    )
    drop: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="probability a sample is dropped")
    duplicate: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="probability a sample is sent twice")
    reorder: float = param(
        0.0, kind="float", lo=0.0, hi=1.0, doc="probability a sample is held behind the next"
    )

    def _validate(self, fail: _Fail) -> None:
        problem = key_expression_problem(self.key, wildcards=True)
        if problem is not None:
            fail("key", f"expected a key expression ({problem}), got {_short(self.key)}")


KILL_RANDOM = "random"
CHAOS_PROCESSES = "camera,lidar,policy,controller"  # the lockstep participants, all restartable


@dataclass(frozen=True)
class NodeFault:
    """Kill one process of the graph at at_s; ``kill: random`` draws the process and the time anew
    in every episode (seeded by the scenario seed, the episode and the fault's place): chaos."""

    kill: str = param(
        kind="choice",
        choices=(*PROCESS_NAMES, KILL_RANDOM),
        doc="the process to kill; random: one of among, drawn per episode",
    )
    restart: bool | None = param(
        kind="bool", optional=True, doc="restart it (null: per the launch description)"
    )
    restart_delay_s: float = param(0.0, kind="float", lo=0.0, hi=600.0, doc="sim time before the restart")
    among: str = param(
        CHAOS_PROCESSES,
        kind="str",
        doc="kill: random: the processes to draw from, comma-separated (world ends the run)",
    )
    window_s: float = param(
        0.0, kind="float", lo=0.0, hi=600.0, doc="kill: random: the time is drawn in [at_s, at_s + window_s]"
    )

    def among_names(self) -> tuple[str, ...]:
        return tuple(n.strip() for n in self.among.split(",") if n.strip())

    def candidates(self) -> tuple[str, ...]:
        """The processes this fault may kill."""
        return self.among_names() if self.kill == KILL_RANDOM else (self.kill,)

    def draw(self, seed: int, episode: int, index: int, at_s: float) -> tuple[str, float]:
        """(process, episode-relative sim time) of this fault's kill in ``episode``; a function of
        the scenario seed, the episode and the fault's index in the file."""
        if self.kill != KILL_RANDOM:
            return self.kill, at_s
        import numpy as np

        rng = np.random.default_rng([seed, episode, index])
        names = self.among_names()
        return names[int(rng.integers(len(names)))], at_s + float(rng.uniform(0.0, self.window_s))

    def _validate(self, fail: _Fail) -> None:
        names = self.among_names()
        if not names or any(n not in PROCESS_NAMES for n in names) or len(set(names)) != len(names):
            fail(
                "among",
                f"expected distinct names of {', '.join(PROCESS_NAMES)}, comma-separated, "
                f"got {_short(self.among)}",
            )


@dataclass(frozen=True)
class ObstacleFault:
    """An object placed at at_s: at (x_m, y_m) in the dock frame, or on the start-dock line."""

    shape: str = param("box", kind="choice", choices=("box", "cylinder"), doc="primitive")
    size_m: tuple[float, ...] = param(
        (0.3, 0.3, 0.5), kind="vec", length=3, lo=0.0, hi=10.0, doc="box extents, or (diameter, -, height)"
    )
    x_m: float | None = param(
        kind="float", optional=True, lo=-50.0, hi=50.0, doc="dock-frame x (out of face)"
    )
    y_m: float | None = param(kind="float", optional=True, lo=-50.0, hi=50.0, doc="dock-frame y")
    path_fraction: float | None = param(
        kind="float", optional=True, lo=0.0, hi=1.0, doc="instead of x/y: fraction along start->dock line"
    )
    yaw_deg: float = param(0.0, kind="float", lo=-180.0, hi=180.0, doc="orientation")
    velocity_mps: tuple[float, ...] = param(
        (0.0, 0.0), kind="vec", length=2, lo=-3.0, hi=3.0, doc="dock-frame velocity (moving obstacle)"
    )

    def _validate(self, fail: _Fail) -> None:
        has_xy = self.x_m is not None or self.y_m is not None
        if has_xy and self.path_fraction is not None:
            fail("", "expected either x_m/y_m or path_fraction, not both")
        if not has_xy and self.path_fraction is None:
            fail("", "expected a placement: x_m and y_m, or path_fraction")
        if has_xy and (self.x_m is None or self.y_m is None):
            fail("", "expected both x_m and y_m")


@dataclass(frozen=True)
class OcclusionFault:
    """An object between robot and dock that hides part of the dock face."""

    covers: float = param(
        0.5, kind="float", lo=0.0, hi=1.0, lo_open=True, doc="fraction of the face width hidden"
    )
    side: str = param("left", kind="choice", choices=("left", "right", "center"), doc="which part is hidden")
    distance_m: float = param(0.4, kind="float", lo=0.05, hi=5.0, doc="distance in front of the dock face")
    height_m: float = param(0.6, kind="float", lo=0.0, hi=3.0, lo_open=True, doc="height of the occluder")


FAULT_TYPES: dict[str, type] = {
    "odometry": OdometryFault,
    "pose_drift": PoseDriftFault,
    "lighting": LightingFault,
    "camera": CameraFault,
    "depth": DepthFault,
    "lidar": LidarFault,
    "imu": ImuFault,
    "link": LinkFault,
    "node": NodeFault,
    "obstacle": ObstacleFault,
    "occlusion": OcclusionFault,
}


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` (a key of :data:`FAULT_TYPES`) with its parameters, active from at_s.

    ``duration_s`` None means "until the end of the episode". Times are sim time from the
    start of each episode.
    """

    kind: str
    params: Any
    at_s: float = 0.0
    duration_s: float | None = None
    line: int | None = None

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.at_s + self.duration_s

    def active(self, t_s: float) -> bool:
        return self.at_s <= t_s < self.end_s

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"at_s": self.at_s}
        if self.duration_s is not None:
            d["duration_s"] = self.duration_s
        d[self.kind] = _as_plain(self.params)
        return d


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario. Build with :func:`load_scenario` / :func:`parse_scenario`."""

    name: str = param(
        kind="str",
        doc=f"scenario name: letters, digits, _ . - (starting with a letter or digit), at most "
        f"{MAX_NAME_LENGTH} characters; names the run directory and the JUnit case",
    )
    description: str = param("", kind="str", allow_empty=True, doc="free text")
    seed: int = param(0, kind="int", lo=0, hi=2**32 - 1, doc="episode i uses seed + i")
    episodes: int = param(1, kind="int", lo=1, hi=100000, doc="number of episodes")
    mode: str = param("lockstep", kind="choice", choices=MODES, doc="time model")
    world: WorldSpec = param(kind="nested", nested=WorldSpec, doc="scene")
    robot: RobotSpec = param(kind="nested", nested=RobotSpec, doc="robot")
    policy: str = param("expert", kind="choice", choices=KNOWN_POLICIES, doc="policy name")
    policy_args: dict[str, Any] = param(
        {},
        kind="mapping",
        doc="arguments for the policy: fields of its config (expert, marker: checked against it; "
        f"dvdp: ckpt, device); plain values only, at most {MAX_POLICY_ARGS_BYTES // 1024} KiB as JSON",
    )
    sensors: SensorsSpec = param(kind="nested", nested=SensorsSpec, doc="sensor settings")
    record: RecordSpec = param(kind="nested", nested=RecordSpec, doc="MCAP recording")
    faults: tuple[Fault, ...] = ()
    pass_: PassCriteria = field(default_factory=PassCriteria)
    source: str = "<string>"

    @property
    def criteria(self) -> PassCriteria:
        return self.pass_

    def episode_seeds(self) -> list[int]:
        return [self.seed + i for i in range(self.episodes)]

    def faults_of(self, kind: str) -> list[Fault]:
        return [f for f in self.faults if f.kind == kind]

    def with_overrides(
        self,
        *,
        policy: str | None = None,
        episodes: int | None = None,
        seed: int | None = None,
        record_images: str | None = None,
    ) -> Scenario:
        """Apply the ``cosim run`` flags; values are validated like file values."""
        changes: dict[str, Any] = {}
        if record_images is not None:
            if record_images not in IMAGE_RECORDING:
                raise ScenarioError(
                    "--record-images",
                    None,
                    "record.images",
                    f"expected one of {', '.join(IMAGE_RECORDING)}, got {record_images!r}",
                )
            changes["record"] = dataclasses.replace(self.record, images=record_images)
        if policy is not None:
            if not isinstance(policy, str) or not policy:
                raise ScenarioError("--policy", None, "policy", f"expected a policy name, got {policy!r}")
            changes["policy"] = policy
            # The file's policy_args were checked for the file's policy; the policy process of
            # this one would refuse them at start, after the other processes are up.
            problem = policy_args_problem(policy, self.policy_args)
            if problem is not None:
                key, message = problem
                raise ScenarioError(
                    "--policy", None, _join("policy_args", key), f"with --policy {policy}: {message}"
                )
        if episodes is not None:
            if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
                raise ScenarioError(
                    "--episodes", None, "episodes", f"expected an integer >= 1, got {episodes!r}"
                )
            changes["episodes"] = episodes
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
                raise ScenarioError(
                    "--seed", None, "seed", f"expected an integer in [0, 2**32), got {seed!r}"
                )
            changes["seed"] = seed
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The scenario with every default filled in, in file layout (for reports)."""
        d: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name in ("source", "faults", "pass_"):
                continue
            d[f.name] = _as_plain(getattr(self, f.name))
        d["faults"] = [fa.to_dict() for fa in self.faults]
        d["pass"] = _as_plain(self.pass_)
        return d


def _as_plain(value: Any) -> Any:
    """Dataclass/tuple tree -> JSON-able dicts and lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _as_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_as_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _as_plain(v) for k, v in value.items()}
    return value


# --------------------------------------------------------------------------------------
# Parsing.
# --------------------------------------------------------------------------------------


class _Fail:
    """Raises ScenarioError anchored at a node; callable as ``fail(subfield, message)``."""

    def __init__(self, source: str, node: yaml.Node | None, path: str) -> None:
        self.source, self.node, self.path = source, node, path

    def __call__(self, sub: str, message: str, node: yaml.Node | None = None) -> None:
        n = node if node is not None else self.node
        line = n.start_mark.line + 1 if n is not None else None
        path = _join(self.path, sub) if sub else self.path
        raise ScenarioError(self.source, line, path, message)


def _join(path: str, key: str) -> str:
    if not path or not key:
        return path or key
    return f"{path}{key}" if key.startswith("[") else f"{path}.{key}"


def _scalar(node: yaml.Node) -> Any:
    # A fresh constructor each time: SafeConstructor caches every node it has built.
    # Only called after _check_document has built every scalar once inside the error handling.
    return yaml.constructor.SafeConstructor().construct_object(node, deep=True)


def _short(value: Any, limit: int = 60) -> str:
    """repr() cut to ``limit`` characters, so an error about a huge value stays readable."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 15]}... ({len(text)} chars)"


def _describe(node: yaml.Node) -> str:
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    value = _scalar(node)
    if value is None:
        return "null"
    return _short(value)


def key_expression_problem(key: str, *, wildcards: bool) -> str | None:
    """What is wrong with ``key`` as a Zenoh key expression of this project, or None.

    ``wildcards``: ``*`` and ``**`` chunks are allowed (link fault keys); without, the key
    is a concrete prefix (a namespace) whose chunks are ROS name tokens. The rules are the
    subset that ``bridge.transport.key_matches`` understands, then Zenoh's own check (which
    also refuses non-canonical forms such as ``**/**``).
    """
    if not key or len(key) > MAX_KEY_LENGTH:
        return f"1 to {MAX_KEY_LENGTH} characters"
    chunk_re = _KEY_CHUNK_RE if wildcards else _NAMESPACE_CHUNK_RE
    for chunk in key.split("/"):
        if not chunk_re.match(chunk):
            if wildcards:
                return "chunks of letters, digits, _ and -, or * or **, joined by single /"
            return "names of letters, digits and _, not starting with a digit, joined by single /"
    try:
        import zenoh
    except ImportError:  # the transport is optional for parsing; the rules above still hold
        return None
    try:
        zenoh.KeyExpr(key)
    except Exception as exc:  # zenoh raises its own ZError
        reason = str(exc).split("`: ", 1)[-1].split(" at ", 1)[0]
        return f"Zenoh refuses it: {reason}"
    return None


def _mapping_items(node: yaml.Node, fail: _Fail) -> Iterator[tuple[str, yaml.Node, yaml.Node]]:
    if not isinstance(node, yaml.MappingNode):
        fail("", f"expected a mapping, got {_describe(node)}")
    seen: set[str] = set()
    for key_node, value_node in node.value:
        key = _scalar(key_node) if isinstance(key_node, yaml.ScalarNode) else None
        if not isinstance(key, str):
            fail("", f"expected string keys, got {_describe(key_node)}", key_node)
        if key in seen:
            fail(key, "duplicate key", key_node)
        seen.add(key)
        yield key, key_node, value_node


def _fmt_num(x: float) -> str:
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:g}"


def _range_text(meta: dict) -> str:
    lo, hi = meta["lo"], meta["hi"]
    if lo is None and hi is None:
        return ""
    left = "(" if meta["lo_open"] else "["
    lo_s = _fmt_num(lo) if lo is not None else "-inf"
    hi_s = _fmt_num(hi) if hi is not None else "inf"
    return f" in {left}{lo_s}, {hi_s}]"


def _check_number(value: Any, meta: dict, integer: bool) -> float | int | None:
    """Returns the number or None when it is of the wrong type or out of range."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    if integer and not isinstance(value, int):
        return None
    if isinstance(value, float) and not math.isfinite(value):
        return None
    lo, hi = meta["lo"], meta["hi"]
    if lo is not None and (value < lo or (meta["lo_open"] and value == lo)):
        return None
    if hi is not None and value > hi:
        return None
    return value if integer else float(value)


def _convert(meta: dict, node: yaml.Node, fail: _Fail) -> Any:
    kind = meta["kind"]
    if meta["optional"] and isinstance(node, yaml.ScalarNode) and _scalar(node) is None:
        return None
    if kind == "nested":
        return _build(meta["nested"], node, fail)
    if kind == "mapping":
        if not isinstance(node, yaml.MappingNode):
            fail("", f"expected a mapping, got {_describe(node)}")
        for _ in _mapping_items(node, fail):
            pass
        return _scalar(node)
    if kind in ("vec", "range"):
        return _convert_list(meta, node, fail)
    if not isinstance(node, yaml.ScalarNode):
        fail("", f"expected {_expect_text(meta)}, got {_describe(node)}")
    value = _scalar(node)
    if kind in ("float", "int"):
        num = _check_number(value, meta, kind == "int")
        if num is None:
            fail("", f"expected {_expect_text(meta)}, got {_describe(node)}")
        return num
    if kind == "bool":
        if not isinstance(value, bool):
            fail("", f"expected true or false, got {_describe(node)}")
        return value
    if kind == "str":
        if not isinstance(value, str) or (not value.strip() and not meta["allow_empty"]):
            fail("", f"expected a non-empty string, got {_describe(node)}")
        return value
    if kind == "choice":
        if value not in meta["choices"]:
            fail("", f"expected {_expect_text(meta)}, got {_describe(node)}")
        return value
    raise AssertionError(f"unknown field kind {kind}")


def _expect_text(meta: dict) -> str:
    kind = meta["kind"]
    if kind == "float":
        return "a number" + _range_text(meta)
    if kind == "int":
        return "an integer" + _range_text(meta)
    if kind == "choice":
        return "one of " + " | ".join(meta["choices"])
    if kind == "vec":
        return f"a list of {meta['length']} numbers" + _range_text(meta)
    if kind == "range":
        return "a number or [min, max] with min <= max" + _range_text(meta)
    if kind == "bool":
        return "true or false"
    if kind == "mapping":
        return "a mapping"
    if kind == "nested":
        return "a mapping"
    return "a string"


def _convert_list(meta: dict, node: yaml.Node, fail: _Fail) -> tuple[float, ...]:
    kind = meta["kind"]
    elem_meta = {**meta, "kind": "float"}
    if kind == "range" and isinstance(node, yaml.ScalarNode):
        num = _check_number(_scalar(node), elem_meta, False)
        if num is None:
            fail("", f"expected {_expect_text(meta)}, got {_describe(node)}")
        return (num, num)
    if not isinstance(node, yaml.SequenceNode):
        fail("", f"expected {_expect_text(meta)}, got {_describe(node)}")
    want = 2 if kind == "range" else meta["length"]
    if len(node.value) != want:
        fail("", f"expected {_expect_text(meta)}, got a list of {len(node.value)}")
    out = []
    for i, item in enumerate(node.value):
        num = _check_number(_scalar(item), elem_meta, False) if isinstance(item, yaml.ScalarNode) else None
        if num is None:
            fail(f"[{i}]", f"expected a number{_range_text(meta)}, got {_describe(item)}", item)
        out.append(num)
    if kind == "range" and out[0] > out[1]:
        fail("", f"expected [min, max] with min <= max, got [{_fmt_num(out[0])}, {_fmt_num(out[1])}]")
    return tuple(out)


def _build(cls: type, node: yaml.Node, fail: _Fail) -> Any:
    """Builds dataclass ``cls`` from a mapping node: unknown keys rejected, defaults filled."""
    fields = {f.name: f for f in dataclasses.fields(cls) if "kind" in f.metadata}
    values: dict[str, Any] = {}
    for key, key_node, value_node in _mapping_items(node, fail):
        f = fields.get(key)
        if f is None:
            allowed = ", ".join(sorted(fields))
            fail(key, f"unknown key (allowed here: {allowed})", key_node)
        values[key] = _convert(f.metadata, value_node, _Fail(fail.source, value_node, _join(fail.path, key)))
    for name, f in fields.items():
        if name not in values and _required(f):
            fail("", f"missing required key '{name}' ({f.metadata['doc']})")
    obj = cls(**values)
    validate = getattr(obj, "_validate", None)
    if validate is not None:
        validate(fail)
    return obj


_FAULT_COMMON = ("at_s", "duration_s")


def _build_fault(node: yaml.Node, fail: _Fail) -> Fault:
    at_s, duration_s = 0.0, None
    kinds: list[tuple[str, yaml.Node, yaml.Node]] = []
    for key, key_node, value_node in _mapping_items(node, fail):
        sub = _Fail(fail.source, value_node, _join(fail.path, key))
        if key == "at_s":
            at_s = _convert({**_NUM, "lo": 0.0, "hi": 1e6}, value_node, sub)
        elif key == "duration_s":
            duration_s = _convert(
                {**_NUM, "lo": 0.0, "hi": 1e6, "lo_open": True, "optional": True}, value_node, sub
            )
        elif key in FAULT_TYPES:
            kinds.append((key, key_node, value_node))
        else:
            allowed = ", ".join((*_FAULT_COMMON, *FAULT_TYPES))
            fail(key, f"unknown key (allowed here: {allowed})", key_node)
    if len(kinds) != 1:
        got = ", ".join(k for k, _, _ in kinds) or "none"
        fail("", f"expected exactly one fault type ({' | '.join(FAULT_TYPES)}), got {got}")
    kind, _, value_node = kinds[0]
    sub = _Fail(fail.source, value_node, _join(fail.path, kind))
    if isinstance(value_node, yaml.ScalarNode) and _scalar(value_node) is None:
        value_node = yaml.MappingNode("tag:yaml.org,2002:map", [], value_node.start_mark, value_node.end_mark)
    params = _build(FAULT_TYPES[kind], value_node, sub)
    return Fault(kind=kind, params=params, at_s=at_s, duration_s=duration_s, line=node.start_mark.line + 1)


_NUM = {
    "kind": "float",
    "doc": "",
    "lo": None,
    "hi": None,
    "lo_open": False,
    "choices": None,
    "length": None,
    "nested": None,
    "optional": False,
    "allow_empty": False,
}


_TAG = "tag:yaml.org,2002:"
_PLAIN_SCALARS = {
    f"{_TAG}str": "text",
    f"{_TAG}int": "an integer",
    f"{_TAG}float": "a number",
    f"{_TAG}bool": "true or false",
    f"{_TAG}null": "null",
}
# Types YAML can express that no scenario field takes; named so the error says what was found.
_REFUSED_TAGS = {
    f"{_TAG}timestamp": "a date or time (quote it to make it text)",
    f"{_TAG}binary": "binary data",
    f"{_TAG}merge": "a merge key (<<); write the keys out",
    f"{_TAG}set": "a set",
    f"{_TAG}omap": "an ordered mapping",
    f"{_TAG}pairs": "a list of pairs",
    f"{_TAG}value": "a value key (=)",
}


class _DocumentError(Exception):
    """Raised inside the composer (which knows no file name); becomes a ScenarioError."""

    def __init__(self, mark: yaml.Mark | None, message: str) -> None:
        super().__init__(message)
        self.mark, self.message = mark, message


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader whose composer refuses nesting beyond MAX_DEPTH.

    PyYAML composes recursively, so a few hundred ``[`` would end in a RecursionError; the
    check runs before descending. Aliases are not expanded here (they stay shared nodes).
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        self._depth += 1
        self._nodes += 1  # aliases included: a file with too many values stops here, not after
        try:
            if self._depth > MAX_DEPTH:
                raise _DocumentError(self.peek_event().start_mark, f"nested deeper than {MAX_DEPTH} levels")
            if self._nodes > MAX_VALUES:
                raise _DocumentError(self.peek_event().start_mark, f"more than {MAX_VALUES} values")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _compose(text: str, source: str) -> yaml.Node | None:
    loader = None
    try:
        loader = _BoundedLoader(text)  # the reader refuses non-printable characters right here
        return loader.get_single_node()
    except _DocumentError as exc:
        line = exc.mark.line + 1 if exc.mark is not None else None
        raise ScenarioError(source, line, "", exc.message) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise ScenarioError(source, line, "", f"invalid YAML: {exc.problem or exc}") from None
    except yaml.YAMLError as exc:
        raise ScenarioError(source, None, "", f"invalid YAML: {exc}") from None
    finally:
        if loader is not None:
            loader.dispose()


def _check_scalar(node: yaml.ScalarNode, source: str, path: str) -> Any:
    """Builds one scalar, turning every failure of YAML's constructors into a ScenarioError."""
    line = node.start_mark.line + 1
    kind = _PLAIN_SCALARS.get(node.tag)
    if kind is None:
        what = _REFUSED_TAGS.get(node.tag, f"the tag {_short(node.tag)}")
        raise ScenarioError(
            source, line, path, f"expected a plain value (text, number, true/false, null), got {what}"
        )
    if kind in ("an integer", "a number") and len(node.value) > MAX_NUMBER_CHARS:
        raise ScenarioError(
            source,
            line,
            path,
            f"expected a number of at most {MAX_NUMBER_CHARS} characters, got {len(node.value)}",
        )
    try:
        return _scalar(node)
    except Exception:  # int(), float(), bool table lookups: each fails its own way on bad text
        raise ScenarioError(source, line, path, f"cannot read {_short(node.value)} as {kind}") from None


def _check_document(root: yaml.Node, source: str) -> None:
    """Walks the composed document once, as expanded, before any field is converted.

    Refuses what the field conversion must never meet: more than MAX_VALUES values once aliases
    are expanded (an alias bomb composes in milliseconds and would expand later, in a run),
    recursive aliases, non-plain types and scalars YAML's constructors cannot build. Iterative,
    so no input depth reaches Python's recursion limit.
    """
    stack: list[tuple[yaml.Node, str, int, frozenset[int]]] = [(root, "", 1, frozenset())]
    count = 0
    while stack:
        node, path, depth, ancestors = stack.pop()
        line = node.start_mark.line + 1
        count += 1
        if count > MAX_VALUES:
            raise ScenarioError(
                source,
                line,
                path,
                f"more than {MAX_VALUES} values once aliases are expanded (an alias bomb?)",
            )
        if depth > MAX_DEPTH:
            raise ScenarioError(
                source, line, path, f"nested deeper than {MAX_DEPTH} levels (through aliases)"
            )
        if isinstance(node, yaml.ScalarNode):
            _check_scalar(node, source, path)
            continue
        if id(node) in ancestors:
            raise ScenarioError(source, line, path, "recursive alias: an anchor is used inside itself")
        inner = ancestors | {id(node)}
        if isinstance(node, yaml.SequenceNode):
            if node.tag != f"{_TAG}seq":
                what = _REFUSED_TAGS.get(node.tag, f"the tag {_short(node.tag)}")
                raise ScenarioError(source, line, path, f"expected a plain list, got {what}")
            for i in range(len(node.value) - 1, -1, -1):
                stack.append((node.value[i], f"{path}[{i}]", depth + 1, inner))
            continue
        if node.tag != f"{_TAG}map":
            what = _REFUSED_TAGS.get(node.tag, f"the tag {_short(node.tag)}")
            raise ScenarioError(source, line, path, f"expected a plain mapping, got {what}")
        children = []
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise ScenarioError(
                    source,
                    key_node.start_mark.line + 1,
                    path,
                    f"expected string keys, got {_describe(key_node)}",
                )
            key = _check_scalar(key_node, source, path)
            if not isinstance(key, str):
                raise ScenarioError(
                    source, key_node.start_mark.line + 1, path, f"expected string keys, got {_short(key)}"
                )
            children.append((value_node, _join(path, key), depth + 1, inner))
        stack.extend(reversed(children))


def _plain_value_problem(default: Any, value: Any) -> str | None:
    """Whether ``value`` has the type of the config field whose default is ``default``."""
    if isinstance(default, bool):
        return None if isinstance(value, bool) else f"expected true or false, got {_short(value)}"
    if isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
        return None if ok else f"expected an integer, got {_short(value)}"
    if isinstance(default, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        return None if ok else f"expected a finite number, got {_short(value)}"
    if isinstance(default, str):
        return None if isinstance(value, str) else f"expected text, got {_short(value)}"
    if isinstance(default, tuple | list):
        return None if isinstance(value, list) else f"expected a list, got {_short(value)}"
    return None  # None or another default: the config's own checks decide


def _non_finite_path(value: Any, path: str) -> str | None:
    """Path of the first NaN or infinity in a plain tree (depth is bounded by MAX_DEPTH)."""
    if isinstance(value, float) and not math.isfinite(value):
        return path
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite_path(item, f"{path}[{key}]" if isinstance(key, int) else _join(path, key))
        if found is not None:
            return found
    return None


def policy_args_problem(policy: str, args: Mapping[str, Any]) -> tuple[str, str] | None:
    """``(key, message)`` of the first reason the policy process would refuse ``args``, or None.

    For every policy: JSON-able plain values, at most MAX_POLICY_ARGS_BYTES (they travel on
    the policy process's command line). For a policy registered with ``checks_args`` (``expert``
    and ``marker``): every key a field of the config dataclass registered for the policy, of that
    field's type, or one of its ``ignored_args`` (``dvdp`` arguments are checked by that policy's
    preflight when it loads its checkpoint).
    """
    bad = _non_finite_path(args, "")
    if bad is not None:
        return bad, "expected a finite number (NaN and infinity cannot be passed on)"
    encoded = json.dumps(args)
    if len(encoded) > MAX_POLICY_ARGS_BYTES:
        return "", (
            f"{len(encoded)} bytes as JSON; at most {MAX_POLICY_ARGS_BYTES} "
            "(policy arguments are passed on a command line)"
        )
    from policies.registry import get_policy_config, get_policy_spec

    if policy not in KNOWN_POLICIES or not get_policy_spec(policy).checks_args:
        return None
    spec = get_policy_spec(policy)
    fields = {f.name: f for f in dataclasses.fields(spec.config_cls)}
    # The policy node sets contact_offset_m from the robot model; the expert ignores ckpt (so a
    # learned policy's scenario can be re-run with --policy expert).
    settable = sorted(n for n in fields if n != "contact_offset_m")
    ignored = spec.ignored_args
    checked = {}
    for key, value in args.items():
        if key in ignored:
            continue
        if key == "contact_offset_m":
            return key, "set from the robot model by the policy process, not in policy_args"
        if key not in settable:
            return key, f"unknown key for policy {policy} (allowed here: {', '.join(settable)})"
        f = fields[key]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        problem = _plain_value_problem(default, value)
        if problem is not None:
            return key, problem
        checked[key] = value
    try:
        get_policy_config(policy, **checked)
    except (TypeError, ValueError) as exc:
        return "", str(exc)
    return None


def parse_scenario(text: str, source_name: str = "<string>") -> Scenario:
    """Parses scenario YAML text; errors name ``source_name``, the line and the field."""
    if len(text) > MAX_FILE_BYTES:
        raise ScenarioError(
            source_name, None, "", f"{len(text)} characters; a scenario may hold at most {MAX_FILE_BYTES}"
        )
    root = _compose(text, source_name)
    if root is None:
        raise ScenarioError(
            source_name, None, "", "expected a mapping with at least 'name', got an empty file"
        )
    _check_document(root, source_name)
    fail = _Fail(source_name, root, "")
    top: dict[str, Any] = {}
    key_nodes: dict[str, yaml.Node] = {}
    faults: list[Fault] = []
    criteria = PassCriteria()
    fields = {f.name: f for f in dataclasses.fields(Scenario) if "kind" in f.metadata}
    allowed = ", ".join(sorted([*fields, "faults", "pass"]))
    for key, key_node, value_node in _mapping_items(root, fail):
        sub = _Fail(source_name, value_node, key)
        key_nodes[key] = value_node
        if key == "faults":
            if isinstance(value_node, yaml.ScalarNode) and _scalar(value_node) is None:
                continue
            if not isinstance(value_node, yaml.SequenceNode):
                sub("", f"expected a list of faults, got {_describe(value_node)}")
            for i, item in enumerate(value_node.value):
                faults.append(_build_fault(item, _Fail(source_name, item, f"faults[{i}]")))
        elif key == "pass":
            criteria = _build(PassCriteria, value_node, sub)
        elif key in fields:
            top[key] = _convert(fields[key].metadata, value_node, sub)
        else:
            fail(key, f"unknown key (allowed here: {allowed})", key_node)
    if "name" not in top:
        fail("", "missing required key 'name' (scenario name)")
    name_fail = _Fail(source_name, key_nodes["name"], "name")
    if len(top["name"]) > MAX_NAME_LENGTH:
        name_fail("", f"expected at most {MAX_NAME_LENGTH} characters, got {len(top['name'])}")
    if not _NAME_RE.match(top["name"]):
        name_fail("", f"expected letters, digits, _ . - only, got {_short(top['name'])}")
    if "policy_args" in top:
        problem = policy_args_problem(top.get("policy", "expert"), top["policy_args"])
        if problem is not None:
            args_node = key_nodes["policy_args"]
            key, message = problem
            top_key = re.split(r"[.\[]", key, maxsplit=1)[0]
            at = next((v for k, v in args_node.value if top_key and _scalar(k) == top_key), args_node)
            _Fail(source_name, at, _join("policy_args", key))("", message)
    scenario = Scenario(**top, faults=tuple(faults), pass_=criteria, source=source_name)
    _check_runnable(scenario, source_name, key_nodes)
    return scenario


def _node_at(node: yaml.Node | None, keys: tuple[str, ...]) -> yaml.Node | None:
    """The YAML node under ``keys`` of a mapping node (the deepest one found: for its line)."""
    for key in keys:
        if not isinstance(node, yaml.MappingNode):
            return node
        node = next((v for k, v in node.value if _scalar(k) == key), node)
    return node


def _check_runnable(sc: Scenario, source: str, key_nodes: dict[str, yaml.Node]) -> None:
    """What each field allows alone can still not run together: refused here, file and line named.

    A fault timed at or after the episode's end would never act (a silent no-op that looks like a
    robustness pass); a start no room of the scene can hold would fail when the episode begins.
    """
    for i, f in enumerate(sc.faults):
        if f.at_s >= sc.pass_.timeout_s:
            raise ScenarioError(
                source,
                f.line,
                f"faults[{i}].at_s",
                f"{f.at_s:g} s is at or after the episode's end (pass.timeout_s {sc.pass_.timeout_s:g} s): "
                "the fault would never act",
            )
    from cosim.sim.rooms import max_start_distance_m

    dist = sc.robot.start.distance_m
    nearest = float(dist if isinstance(dist, int | float) else dist[0])
    reach = max_start_distance_m(sc.world.scene)
    if nearest > reach:
        node = _node_at(key_nodes.get("robot"), ("start", "distance_m"))
        raise ScenarioError(
            source,
            node.start_mark.line + 1 if node is not None else None,
            "robot.start.distance_m",
            f"the nearest start, {nearest:g} m from the dock, is farther than any room of scene "
            f"{sc.world.scene} allows ({reach:.1f} m, its largest room's diagonal)",
        )


def load_scenario(path: str | Path) -> Scenario:
    """Reads and validates a scenario file. Raises :class:`ScenarioError` (never OSError).

    Only a regular file of at most MAX_FILE_BYTES is read; the check runs on the opened file
    (no race with a swap), and O_NONBLOCK keeps a FIFO from blocking the open.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ScenarioError(str(p), None, "", f"cannot read the file: {exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ScenarioError(str(p), None, "", "cannot read the file: not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise ScenarioError(
                str(p),
                None,
                "",
                f"the file has {st.st_size} bytes; a scenario may have at most {MAX_FILE_BYTES}",
            )
        with os.fdopen(fd, "rb", closefd=False) as f:
            raw = f.read(MAX_FILE_BYTES + 1)  # the file may have grown since fstat
    except OSError as exc:
        raise ScenarioError(str(p), None, "", f"cannot read the file: {exc}") from None
    finally:
        os.close(fd)
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(str(p), None, "", f"the file has more than {MAX_FILE_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            str(p), None, "", f"cannot read the file: not UTF-8 text ({exc.reason})"
        ) from None
    scenario = parse_scenario(text, str(p))
    log.debug("loaded scenario %s from %s (%d faults)", scenario.name, p, len(scenario.faults))
    return scenario


# --------------------------------------------------------------------------------------
# Documentation generated from the specs above.
# --------------------------------------------------------------------------------------


def _default_text(f: dataclasses.Field) -> str:
    if f.metadata.get("kind") == "nested":
        return "(section)"
    if _required(f):
        return "required"
    value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if value is None:
        return "null"
    if isinstance(value, tuple):
        return "[" + ", ".join(_fmt_num(v) for v in value) + "]"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return _fmt_num(value)
    if isinstance(value, str):
        return value if value else '""'
    return str(value)


def _rows(cls: type, prefix: str) -> Iterator[str]:
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if "kind" not in meta:
            continue
        name = f"{prefix}{f.name}"
        if meta["kind"] == "nested":
            yield from _rows(meta["nested"], name + ".")
            continue
        expect = _expect_text(meta) + (" or null" if meta["optional"] else "")
        cells = (f"`{name}`", expect, _default_text(f), meta["doc"])
        yield "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def format_reference() -> str:
    """Markdown reference of the whole scenario format: fields, types, ranges, defaults."""
    lines = ["| field | expected | default | meaning |", "|---|---|---|---|"]
    lines += _rows(Scenario, "")
    lines += _rows(PassCriteria, "pass.")
    lines.append(
        "| `faults[i].at_s` | a number in [0, 1000000] | 0 | sim time the fault starts, per episode |"
    )
    lines.append(
        "| `faults[i].duration_s` | a number in (0, 1000000] or null | null | lasts (null: to the end) |"
    )
    lines.append(f"| `faults[i].<type>` | exactly one of {', '.join(FAULT_TYPES)} | required | the fault |")
    for kind, cls in FAULT_TYPES.items():
        lines += _rows(cls, f"faults[i].{kind}.")
    return "\n".join(lines) + "\n"


def format_document() -> str:
    """``docs/scenario_format.md``: the limits on a file, then :func:`format_reference`."""
    return f"""# Scenario file format

Generated by `cosim scenario reference` from `cosim/scenario.py` (a test checks the two agree).
`cosim scenario validate FILE` checks a file without running it: exit 0, or exit 2 with
`file:line: field: what was expected`. Everything a run would refuse is refused there, before
any process starts; `cosim suite DIR` reports such a file as a failed JUnit case and runs the
others.

## Limits

A scenario file comes from outside the repository, so what it may hold is bounded:

| what | limit |
|---|---|
| file | a regular file (not a device or FIFO) of at most {MAX_FILE_BYTES} bytes, UTF-8 |
| nesting of mappings and lists | {MAX_DEPTH} levels |
| values in the file, every alias expanded | {MAX_VALUES} |
| aliases | not recursive (an anchor may not be used inside itself) |
| types | plain YAML only: text, integers, numbers, true/false, null, lists, mappings with text keys; \
dates, binary, sets, merge keys (`<<`) and custom tags are refused (quote a date to make it text) |
| one number | {MAX_NUMBER_CHARS} characters |
| `name` | 1 to {MAX_NAME_LENGTH} of letters, digits, `_ . -`, starting with a letter or digit |
| `robot.namespace` | names of letters, digits and `_` (not starting with a digit) joined by `/` |
| `faults[i].link.key` | at most {MAX_KEY_LENGTH} characters: chunks of letters, digits, `_ -`, or `*` \
or `**`, joined by `/`, in Zenoh's canonical form (no `**/**`) |
| `faults[i].node.kill` | one of {", ".join(PROCESS_NAMES)}, or {KILL_RANDOM}: a process of \
`among` and a time in `[at_s, at_s + window_s]` drawn anew each episode from the scenario seed, the \
episode and the fault's place in the list (chaos; `restart: true` restarts whichever was killed) |
| `faults[i].node.among` | distinct names of {", ".join(PROCESS_NAMES)}, comma-separated |
| `policy_args` | at most {MAX_POLICY_ARGS_BYTES} bytes as JSON, finite numbers; for `expert` and \
`marker` only fields of the policy's config (`policies/registry.py`) of the field's type; \
`contact_offset_m` comes from the robot model; the expert ignores `ckpt` |

## Fields

{format_reference()}"""
