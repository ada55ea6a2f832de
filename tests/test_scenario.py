"""Scenario format: the ARCHITECTURE.md example parses; every kind of bad input is caught
with the file, the line and the field named; every fault type parses with its defaults."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest

from cosim.scenario import (
    FAULT_TYPES,
    KNOWN_POLICIES,
    SCENES,
    LightingFault,
    OdometryFault,
    ScenarioError,
    format_reference,
    load_scenario,
    parse_scenario,
)

REPO = Path(__file__).resolve().parents[1]
ARCH = REPO.parent / "shared" / "ARCHITECTURE.md"

ARCH_EXAMPLE = """\
name: drift_yaw_bias            # required
description: Gyro bias during the approach
seed: 7                         # episodes use seed, seed+1, ...
episodes: 5
mode: lockstep                  # or realtime
world:
  scene: living_room            # bedroom | living_room | dining_room | study | balcony | yard
  randomize: {textures: true, lighting: true, clutter: 4}
robot:
  start:                        # sampled per episode, relative to the dock's mouth
    distance_m: [1.5, 4.0]
    bearing_deg: [-60, 60]      # where the robot stands, seen from the dock
    heading_deg: [-180, 180]    # which way it faces, relative to facing the dock
policy: expert                  # expert | marker | dvdp (with policy_args)
faults:                         # each starts at at_s and lasts for duration_s (default: to the end)
  - {at_s: 2.0, odometry: {yaw_rate_bias_dps: 2.0, wheel_scale_error: 0.03}}
  - {at_s: 0, lighting: {intensity: 0.3, color: [1.0, 0.6, 1.0]}}
  - {at_s: 0, depth: {noise_scale: 2.0, dropout: 0.05}}
  - {at_s: 5.0, duration_s: 3.0, link: {key: "scout/cmd_vel", delay_ms: 100, drop: 0.1}}
  - {at_s: 4.0, node: {kill: controller}}
pass:
  success_rate_min: 0.8
  final_position_error_m: 0.05  # the seed paper's thresholds
  final_heading_error_deg: 5
  timeout_s: 90
"""


def _arch_yaml() -> str:
    """The example from the shared ARCHITECTURE.md itself when present (so a change there is seen)."""
    if ARCH.exists():
        text = ARCH.read_text()
        m = re.search(r"## Scenario file \(YAML\)\s*```yaml\n(.*?)```", text, re.S)
        if m:
            return m.group(1)
    return ARCH_EXAMPLE


def test_architecture_example_parses_with_its_values():
    s = parse_scenario(_arch_yaml(), "arch.yaml")
    assert (s.name, s.seed, s.episodes, s.mode, s.policy) == ("drift_yaw_bias", 7, 5, "lockstep", "expert")
    assert s.world.scene == "living_room" and s.world.randomize.clutter == 4
    assert s.robot.start.distance_m == (1.5, 4.0)
    assert s.robot.start.bearing_deg == (-60.0, 60.0)
    assert [f.kind for f in s.faults] == ["odometry", "lighting", "depth", "link", "node"]
    odo = s.faults[0]
    assert odo.at_s == 2.0 and odo.duration_s is None and math.isinf(odo.end_s)
    assert odo.params.yaw_rate_bias_dps == 2.0 and odo.params.wheel_scale_error == 0.03
    assert odo.params.slip_rate_hz == OdometryFault().slip_rate_hz  # default filled in
    link = s.faults[3]
    assert link.params.key == "scout/cmd_vel" and link.end_s == 8.0
    assert link.active(5.0) and link.active(7.9) and not link.active(8.0) and not link.active(4.9)
    assert s.faults_of("node")[0].params.kill == "controller"
    assert s.criteria.success_rate_min == 0.8 and s.criteria.timeout_s == 90.0
    assert s.episode_seeds() == [7, 8, 9, 10, 11]


def test_to_dict_round_trips_through_the_parser():
    import yaml

    s = parse_scenario(ARCH_EXAMPLE, "a.yaml")
    d = s.to_dict()
    assert d["pass"]["success_rate_min"] == 0.8 and "pass_" not in d and "source" not in d
    again = parse_scenario(yaml.safe_dump(d), "b.yaml")
    assert again.to_dict() == d


def test_shipped_nominal_scenario_is_the_readme_job():
    s = load_scenario(REPO / "scenarios" / "nominal.yaml")
    assert s.world.scene == "living_room" and s.policy == "expert" and s.episodes == 20
    assert s.robot.start.distance_m == (1.5, 4.0)
    assert s.robot.start.bearing_deg == (-60.0, 60.0)
    assert s.robot.start.heading_deg == (-180.0, 180.0)
    c = s.criteria
    assert (c.success_rate_min, c.final_position_error_m, c.final_heading_error_deg, c.timeout_s) == (
        0.95,
        0.05,
        5.0,
        90.0,
    )
    assert s.faults == ()


def _err(text: str, name: str = "scen.yaml") -> ScenarioError:
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, name)
    return ei.value


def test_unknown_key_names_file_line_and_field():
    text = "name: x\nworld:\n  scene: study\n  randomise: {textures: false}\n"
    e = _err(text, "scenarios/bad.yaml")
    assert e.source == "scenarios/bad.yaml" and e.line == 4 and e.field == "world.randomise"
    assert str(e).startswith("scenarios/bad.yaml:4: world.randomise: unknown key")
    assert "randomize" in e.message  # the allowed keys are listed


def test_unknown_key_inside_a_fault_and_at_top_level():
    e = _err("name: x\nfaults:\n  - at_s: 1\n    odometry: {yaw_bias: 2}\n")
    assert e.field == "faults[0].odometry.yaw_bias" and e.line == 4
    assert "yaw_rate_bias_dps" in e.message
    e = _err("name: x\nepisode: 3\n")
    assert e.field == "episode" and e.line == 2


@pytest.mark.parametrize(
    ("text", "field", "line", "expect"),
    [
        ("name: x\nepisodes: 0\n", "episodes", 2, "integer in [1"),
        ("name: x\nepisodes: 2.5\n", "episodes", 2, "integer"),
        ("name: x\nepisodes: true\n", "episodes", 2, "integer"),
        ("name: x\nseed: -1\n", "seed", 2, "integer in [0"),
        ("name: x\nmode: fast\n", "mode", 2, "lockstep | realtime"),
        ("name: x\nworld: {scene: kitchen}\n", "world.scene", 2, "living_room"),
        ("name: x\npolicy: random\n", "policy", 2, "expert | marker | dvdp"),
        ("name: x\nrobot:\n  start:\n    distance_m: [4, 1.5]\n", "robot.start.distance_m", 4, "min <= max"),
        ("name: x\nrobot:\n  start:\n    distance_m: [0, 2]\n", "robot.start.distance_m[0]", 4, "(0, 50]"),
        (
            "name: x\nrobot:\n  start:\n    bearing_deg: [-200, 0]\n",
            "robot.start.bearing_deg[0]",
            4,
            "[-180, 180]",
        ),
        (
            "name: x\nrobot:\n  start:\n    heading_deg: [1, 2, 3]\n",
            "robot.start.heading_deg",
            4,
            "[min, max]",
        ),
        ("name: x\npass: {success_rate_min: 1.5}\n", "pass.success_rate_min", 2, "[0, 1]"),
        ("name: x\npass: {timeout_s: 0}\n", "pass.timeout_s", 2, "(0, 3600]"),
        ("name: x\npass: {final_position_error_m: fast}\n", "pass.final_position_error_m", 2, "a number"),
        ("name: x\nworld:\n  randomize: {clutter: yes}\n", "world.randomize.clutter", 3, "integer"),
        ("name: x\nworld:\n  randomize: {textures: 1}\n", "world.randomize.textures", 3, "true or false"),
        ("name: x\nfaults:\n  - {at_s: -1, node: {kill: world}}\n", "faults[0].at_s", 3, "[0,"),
        ("name: x\nfaults:\n  - {duration_s: 0, node: {kill: world}}\n", "faults[0].duration_s", 3, "(0,"),
        ("name: x\nfaults:\n  - {lighting: {color: [1, 1]}}\n", "faults[0].lighting.color", 3, "3 numbers"),
        (
            "name: x\nfaults:\n  - {lighting: {color: [1, 3, 1]}}\n",
            "faults[0].lighting.color[1]",
            3,
            "[0, 2]",
        ),
        ("name: x\nfaults:\n  - {link: {drop: 0.1}}\n", "faults[0].link", 3, "missing required key 'key'"),
        ("name: x\nfaults:\n  - {link: {key: 'a b'}}\n", "faults[0].link.key", 3, "key expression"),
        ("name: x\nfaults:\n  - {link: {key: k, drop: 1.5}}\n", "faults[0].link.drop", 3, "[0, 1]"),
        ("name: x\nfaults:\n  - {at_s: 1}\n", "faults[0]", 3, "exactly one fault type"),
        ("name: x\nfaults:\n  - {node: {kill: a}, link: {key: k}}\n", "faults[0]", 3, "got node, link"),
        ("name: x\nfaults:\n  - {obstacle: {}}\n", "faults[0].obstacle", 3, "placement"),
        (
            "name: x\nfaults:\n  - {obstacle: {x_m: 1, path_fraction: 0.5}}\n",
            "faults[0].obstacle",
            3,
            "not both",
        ),
        ("name: x\nfaults:\n  - {obstacle: {x_m: 1}}\n", "faults[0].obstacle", 3, "both x_m and y_m"),
        ("name: x\nfaults: {node: {kill: a}}\n", "faults", 2, "list of faults"),
        ("name: x\npolicy_args: [1, 2]\n", "policy_args", 2, "a mapping"),
        ("name: x\nname: y\n", "name", 2, "duplicate"),
        ("name: 'has space'\n", "name", 1, "letters, digits"),
        ("description: no name\n", "", 1, "missing required key 'name'"),
        ("- just\n- a list\n", "", 1, "expected a mapping"),
    ],
)
def test_bad_values_are_reported_precisely(text, field, line, expect):
    e = _err(text)
    assert e.field == field, str(e)
    assert e.line == line, str(e)
    assert expect in e.message, str(e)
    assert str(e).startswith(f"scen.yaml:{line}: ")


def test_invalid_yaml_and_unreadable_files(tmp_path):
    e = _err("name: x\nworld: {scene: [\n")
    assert "invalid YAML" in e.message and e.line is not None
    e = _err("")
    assert "empty" in e.message
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ScenarioError) as ei:
        load_scenario(missing)
    assert ei.value.source == str(missing) and "cannot read" in ei.value.message


def test_scalar_start_range_means_fixed_value_and_policy_args_are_free_form():
    s = parse_scenario(
        "name: x\npolicy: dvdp\npolicy_args: {ckpt: runs/a.safetensors, model: {depth: 4, heads: [1, 2]}}\n"
        "robot:\n  start: {distance_m: 2.5, bearing_deg: 0, heading_deg: [-10, 10]}\n",
        "p.yaml",
    )
    assert s.robot.start.distance_m == (2.5, 2.5) and s.robot.start.bearing_deg == (0.0, 0.0)
    assert s.policy_args == {"ckpt": "runs/a.safetensors", "model": {"depth": 4, "heads": [1, 2]}}


def test_defaults_for_a_minimal_file():
    s = parse_scenario("name: minimal\n", "m.yaml")
    assert (s.seed, s.episodes, s.mode, s.policy, s.world.scene, s.robot.namespace) == (
        0,
        1,
        "lockstep",
        "expert",
        "living_room",
        "scout",
    )
    assert s.criteria.final_position_error_m == 0.05 and s.criteria.final_heading_error_deg == 5.0
    assert s.source == "m.yaml" and s.faults == ()


FAULT_EXAMPLES = {
    "odometry": "{wheel_scale_error_left: 0.02, wheel_scale_error_right: -0.01, drift_xy_m_sqrt_s: 0.01,"
    " drift_yaw_deg_sqrt_s: 0.5, slip_rate_hz: 0.2, slip_duration_s: 0.5, slip_fraction: 0.8}",
    "pose_drift": "{x_m: 0.2, y_m: -0.1, yaw_deg: 10, position_std_m: 0.05, yaw_std_deg: 2}",
    "lighting": "{intensity: 0.2, azimuth_deg: 45, elevation_deg: 30, ambient: 0.05, night: true,"
    " flicker_hz: 50, flicker_depth: 0.3, ir_tint: 0.7}",
    "camera": "{enabled: false, noise_scale: 3, exposure_gain: 0.5, motion_blur: 2, color_cast: [1, 0.6, 1],"
    " frame_drop: 0.1}",
    "depth": "{noise_scale: 4, dropout: 0.2, holes: false, min_range_m: 0.5, max_range_m: 4,"
    " frame_drop: 0.05}",
    "lidar": "{enabled: true, noise_scale: 2, dropout: 0.5, max_range_m: 10, frame_drop: 0.2}",
    "imu": "{gyro_bias_dps: [0, 0, 1.5], accel_bias_mps2: [0.1, 0, 0], noise_scale: 2}",
    "link": "{key: 'scout/camera/**', delay_ms: 50, jitter_ms: 20, drop: 0.1, duplicate: 0.05, reorder: 0.1}",
    "node": "{kill: controller, restart: true, restart_delay_s: 1.0}",
    "obstacle": "{shape: cylinder, size_m: [0.3, 0.3, 0.6], path_fraction: 0.5, velocity_mps: [0, 0.2]}",
    "occlusion": "{covers: 0.4, side: right, distance_m: 0.3, height_m: 0.5}",
}


def test_every_fault_type_has_an_example_and_parses():
    assert set(FAULT_EXAMPLES) == set(FAULT_TYPES)
    lines = ["name: all_faults", "faults:"]
    for i, (kind, body) in enumerate(FAULT_EXAMPLES.items()):
        lines.append(f"  - {{at_s: {i}, duration_s: 2, {kind}: {body}}}")
    s = parse_scenario("\n".join(lines) + "\n", "all.yaml")
    assert [f.kind for f in s.faults] == list(FAULT_EXAMPLES)
    for i, f in enumerate(s.faults):
        assert isinstance(f.params, FAULT_TYPES[f.kind])
        assert f.at_s == i and f.end_s == i + 2 and f.line == 3 + i
    by = {f.kind: f.params for f in s.faults}
    assert by["odometry"].wheel_scale_error_left == 0.02 and by["odometry"].slip_fraction == 0.8
    assert by["pose_drift"].yaw_deg == 10.0
    assert by["lighting"].night is True and by["lighting"].ir_tint == 0.7
    assert by["lighting"].color == LightingFault().color  # default kept
    assert by["camera"].enabled is False and by["camera"].color_cast == (1.0, 0.6, 1.0)
    assert by["depth"].holes is False and by["depth"].max_range_m == 4.0
    assert by["imu"].gyro_bias_dps == (0.0, 0.0, 1.5)
    assert by["link"].key == "scout/camera/**" and by["link"].reorder == 0.1
    assert by["node"].restart is True
    assert by["obstacle"].shape == "cylinder" and by["obstacle"].x_m is None
    assert by["occlusion"].side == "right"


@pytest.mark.parametrize("kind", sorted(FAULT_TYPES))
def test_each_fault_rejects_an_out_of_range_value(kind):
    """For every numeric parameter with an upper bound, a value above it is an error there."""
    cls = FAULT_TYPES[kind]
    base = {"link": "key: k, ", "node": "kill: world, ", "obstacle": "path_fraction: 0.5, "}.get(kind, "")
    checked = 0
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta["kind"] != "float" or meta["hi"] is None:
            continue
        text = f"name: x\nfaults:\n  - {{{kind}: {{{base}{f.name}: {meta['hi'] * 2 + 1}}}}}\n"
        e = _err(text)
        assert e.field == f"faults[0].{kind}.{f.name}" and e.line == 3, str(e)
        checked += 1
    assert checked > 0 or kind == "imu"


def test_fault_with_null_body_uses_defaults():
    s = parse_scenario("name: x\nfaults:\n  - {at_s: 1, lighting: }\n", "n.yaml")
    assert s.faults[0].params == LightingFault()


def test_overrides_from_the_command_line():
    s = parse_scenario("name: x\nseed: 3\nepisodes: 4\n", "o.yaml")
    t = s.with_overrides(policy="marker", episodes=2, seed=10)
    assert (t.policy, t.episodes, t.seed, t.episode_seeds()) == ("marker", 2, 10, [10, 11])
    assert s.episodes == 4  # the original is unchanged
    with pytest.raises(ScenarioError, match="episodes"):
        s.with_overrides(episodes=0)


def test_reference_documents_every_field_once():
    ref = format_reference()
    for kind, cls in FAULT_TYPES.items():
        for f in dataclasses.fields(cls):
            assert ref.count(f"`faults[i].{kind}.{f.name}`") == 1
    assert "`pass.success_rate_min`" in ref and "`robot.start.distance_m`" in ref
    assert all(s in ref for s in SCENES) and all(p in ref for p in KNOWN_POLICIES)
    # every row has four cells (pipes inside cells are escaped)
    for row in ref.strip().splitlines():
        assert len(re.split(r"(?<!\\)\|", row)) == 6, row
