"""Scenario files: the YAML format of ``ARCHITECTURE.md``, parsed strictly and validated.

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
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

log = logging.getLogger(__name__)

SCENES = ("bedroom", "living_room", "dining_room", "study", "balcony", "yard")
MODES = ("lockstep", "realtime")
KNOWN_POLICIES = ("expert", "marker", "dvdp")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
_KEY_RE = re.compile(r"^[A-Za-z0-9_\-*$/]+$")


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

    namespace: str = param("scout", kind="str", doc="robot namespace, first part of every robot key")
    start: StartSpec = param(kind="nested", nested=StartSpec, doc="start pose sampling")


@dataclass(frozen=True)
class CameraSpec:
    """D455 stream settings (an extension of ARCHITECTURE.md's format; defaults = the real default mode)."""

    width: int = param(640, kind="int", lo=32, hi=1280, doc="colour and aligned-depth width (px)")
    height: int = param(480, kind="int", lo=24, hi=800, doc="colour and aligned-depth height (px)")
    rate_hz: float = param(15.0, kind="float", lo=0.0, hi=90.0, lo_open=True, doc="frame rate in sim time")


@dataclass(frozen=True)
class LidarSpec:
    """MID-360 settings (an extension of ARCHITECTURE.md's format; defaults = the device's)."""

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
    """What the recorder writes (an extension of ARCHITECTURE.md's format)."""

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


# ---- fault parameter sets (issue 6, section 2) -----------------------------------------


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
    """D455 colour stream imperfections, scaled or switched (sensors issue corruptors)."""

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

    key: str = param(kind="str", doc="Zenoh key expression, e.g. scout/cmd_vel or scout/camera/**")
    delay_ms: float = param(0.0, kind="float", lo=0.0, hi=10000.0, doc="added latency")
    jitter_ms: float = param(
        0.0, kind="float", lo=0.0, hi=10000.0, doc="uniform extra latency in [0, jitter]"
    )
    drop: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="probability a sample is dropped")
    duplicate: float = param(0.0, kind="float", lo=0.0, hi=1.0, doc="probability a sample is sent twice")
    reorder: float = param(
        0.0, kind="float", lo=0.0, hi=1.0, doc="probability a sample is held behind the next"
    )


@dataclass(frozen=True)
class NodeFault:
    """Kill one process of the graph at at_s."""

    kill: str = param(kind="str", doc="process name: world, camera, lidar, policy, controller, recorder")
    restart: bool | None = param(
        kind="bool", optional=True, doc="restart it (null: per the launch description)"
    )
    restart_delay_s: float = param(0.0, kind="float", lo=0.0, hi=600.0, doc="sim time before the restart")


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

    name: str = param(kind="str", doc="scenario name (letters, digits, _ . -); names the JUnit case")
    description: str = param("", kind="str", allow_empty=True, doc="free text")
    seed: int = param(0, kind="int", lo=0, hi=2**32 - 1, doc="episode i uses seed + i")
    episodes: int = param(1, kind="int", lo=1, hi=100000, doc="number of episodes")
    mode: str = param("lockstep", kind="choice", choices=MODES, doc="time model")
    world: WorldSpec = param(kind="nested", nested=WorldSpec, doc="scene")
    robot: RobotSpec = param(kind="nested", nested=RobotSpec, doc="robot")
    policy: str = param("expert", kind="choice", choices=KNOWN_POLICIES, doc="policy name")
    policy_args: dict[str, Any] = param({}, kind="mapping", doc="free-form arguments for the policy (dvdp)")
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
    if not path:
        return key
    return f"{path}{key}" if key.startswith("[") else f"{path}.{key}"


def _scalar(node: yaml.Node) -> Any:
    # A fresh constructor each time: SafeConstructor caches every node it has built.
    return yaml.constructor.SafeConstructor().construct_object(node, deep=True)


def _describe(node: yaml.Node) -> str:
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    value = _scalar(node)
    if value is None:
        return "null"
    return repr(value)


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
    if kind == "link" and not _KEY_RE.match(params.key):
        sub("key", f"expected a key expression (letters, digits, _ - / * $), got {params.key!r}")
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


def parse_scenario(text: str, source_name: str = "<string>") -> Scenario:
    """Parses scenario YAML text; errors name ``source_name``, the line and the field."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise ScenarioError(source_name, line, "", f"invalid YAML: {exc.problem or exc}") from None
    except yaml.YAMLError as exc:
        raise ScenarioError(source_name, None, "", f"invalid YAML: {exc}") from None
    if root is None:
        raise ScenarioError(
            source_name, None, "", "expected a mapping with at least 'name', got an empty file"
        )
    fail = _Fail(source_name, root, "")
    top: dict[str, Any] = {}
    faults: list[Fault] = []
    criteria = PassCriteria()
    fields = {f.name: f for f in dataclasses.fields(Scenario) if "kind" in f.metadata}
    allowed = ", ".join(sorted([*fields, "faults", "pass"]))
    for key, key_node, value_node in _mapping_items(root, fail):
        sub = _Fail(source_name, value_node, key)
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
    if not _NAME_RE.match(top["name"]):
        _Fail(source_name, root, "name")("", f"expected letters, digits, _ . - only, got {top['name']!r}")
    return Scenario(**top, faults=tuple(faults), pass_=criteria, source=source_name)


def load_scenario(path: str | Path) -> Scenario:
    """Reads and validates a scenario file. Raises :class:`ScenarioError` (never OSError)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(str(p), None, "", f"cannot read the file: {exc}") from None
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
