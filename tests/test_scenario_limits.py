"""What validates, runs: every documented numeric limit of the scenario format, at the limit and
just beyond it. At the limit the scenario is accepted and a short episode runs without an
exception; beyond it, the scenario is refused with its file and line, before anything runs."""

from __future__ import annotations

import dataclasses

import pytest

from cosim import scenario as S
from cosim.run.graph import InProcessUnsupported, run_in_process
from cosim.scenario import FAULT_TYPES, ScenarioError, parse_scenario

SECTIONS = {"sensors.camera": S.CameraSpec, "sensors.lidar": S.LidarSpec, "world.randomize": S.Randomize}
DEFAULTS = {
    "sensors.camera": {"width": 160, "height": 120, "rate_hz": 5},
    "sensors.lidar": {},
    "world.randomize": {"textures": False, "lighting": False, "clutter": 0},
}
REQUIRED_FILL = {"key": "cmd_vel", "kill": "controller"}
# An obstacle needs a placement: x_m with y_m, or path_fraction.
PLACEMENT = {"x_m": ", y_m: 0.5", "y_m": ", x_m: 1.0", "path_fraction": ""}


def _limits(cls) -> list[tuple[str, float, float]]:
    """(field, value at the limit, value just beyond) of each bounded number of ``cls``."""
    out = []
    for f in dataclasses.fields(cls):
        m = f.metadata
        if m.get("kind") not in ("float", "int"):
            continue
        step = 1 if m["kind"] == "int" else 1e-3
        if m.get("hi") is not None:
            out.append((f.name, m["hi"], m["hi"] + step))
        if m.get("lo") is not None and not m.get("lo_open"):
            out.append((f.name, m["lo"], m["lo"] - step))
    return out


def _flow(d: dict) -> str:
    return "{" + ", ".join(f"{k}: {str(v).lower() if isinstance(v, bool) else v}" for k, v in d.items()) + "}"


def _text(section: str | None = None, values: dict | None = None, fault: str = "") -> str:
    parts = {k: dict(v) for k, v in DEFAULTS.items()}
    if section is not None:
        parts[section].update(values or {})
    return f"""name: limits
seed: 1
episodes: 1
world: {{scene: bedroom, randomize: {_flow(parts["world.randomize"])}}}
robot: {{start: {{distance_m: [1.3, 1.3], bearing_deg: [0, 0], heading_deg: [0, 0]}}}}
sensors: {{camera: {_flow(parts["sensors.camera"])}, lidar: {_flow(parts["sensors.lidar"])}}}
policy: expert
faults: [{fault}]
pass: {{timeout_s: 1.0}}
"""


CASES = [
    (f"{sec}.{name}", _text(sec, {name: at}), _text(sec, {name: beyond}))
    for sec, cls in SECTIONS.items()
    for name, at, beyond in _limits(cls)
]
for kind, cls in FAULT_TYPES.items():
    required = {
        f.name for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }  # fmt: skip
    for name, at, beyond in _limits(cls):
        fill = "".join(f", {r}: {REQUIRED_FILL[r]}" for r in sorted(required - {name}))
        if kind == "obstacle":
            fill += PLACEMENT.get(name, ", path_fraction: 0.5")
        CASES.append(
            (f"faults.{kind}.{name}", _text(fault=f"{{at_s: 0.2, {kind}: {{{name}: {at}{fill}}}}}"),
             _text(fault=f"{{at_s: 0.2, {kind}: {{{name}: {beyond}{fill}}}}}"))
        )  # fmt: skip


@pytest.mark.integration
def test_every_limit_runs_at_the_limit_and_is_refused_beyond_it():
    assert len(CASES) >= 60  # every fault family and the sensors, not a sample
    crashed, accepted_beyond = [], []
    for name, at, beyond in CASES:
        sc = parse_scenario(at, f"{name}.yaml")  # at the limit: accepted
        try:
            run_in_process(
                sc, with_camera=name.startswith(("sensors.camera", "faults.lighting", "faults.camera"))
            )
        except InProcessUnsupported:
            pass  # a node fault: refused in-process by design, run as processes by cosim run
        except Exception as exc:  # what validate accepts must run
            crashed.append(f"{name}: {type(exc).__name__}: {exc}")
        try:
            parse_scenario(beyond, f"{name}.yaml")
            accepted_beyond.append(name)
        except ScenarioError as err:
            assert err.line is not None and f"{name}.yaml" in str(err), err
    assert crashed == [] and accepted_beyond == []
