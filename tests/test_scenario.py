"""Scenario format: the docs/architecture.md example parses; every kind of bad input is caught
with the file, the line and the field named; every fault type parses with its defaults."""

from __future__ import annotations

import dataclasses
import math
import os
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
ARCH = REPO / "docs" / "architecture.md"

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
    """The example of docs/architecture.md itself (so a change there is seen)."""
    m = re.search(r"## Scenario file \(YAML\).*?```yaml\n(.*?)```", ARCH.read_text(), re.S)
    assert m, f"{ARCH}: no scenario example"
    return m.group(1)


def test_architecture_example_parses_with_its_values():
    s = parse_scenario(_arch_yaml(), "arch.yaml")
    assert (s.name, s.seed, s.episodes, s.mode, s.policy) == ("drift_yaw_bias", 7, 5, "lockstep", "expert")
    assert s.world.scene == "living_room" and s.world.randomize.clutter == 4
    assert s.robot.start.distance_m == (1.5, 4.0)
    assert s.robot.start.bearing_deg == (-60.0, 60.0)
    assert s.robot.namespace == "scout" and s.policy_args == {}
    assert (s.sensors.camera.width, s.sensors.camera.height, s.sensors.camera.rate_hz) == (640, 480, 15.0)
    assert (s.sensors.lidar.rate_hz, s.sensors.lidar.points_per_s) == (10.0, 200_000.0)
    assert (s.record.images, s.record.jpeg_quality) == ("compressed", 90)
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
    assert s.world.scene == "living_room" and s.policy == "dvdp" and s.episodes == 20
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
        (  # no bedroom is 30 m across: the start could never be placed
            "name: x\nworld: {scene: bedroom}\nrobot:\n  start:\n    distance_m: [30, 31]\n",
            "robot.start.distance_m",
            5,
            "farther than any room of scene bedroom allows (6.7 m",
        ),
        (  # a fault after the episode's end would never act
            "name: x\npass: {timeout_s: 60}\nfaults:\n  - {at_s: 60, odometry: {wheel_scale_error: 0.01}}\n",
            "faults[0].at_s",
            4,
            "at or after the episode's end (pass.timeout_s 60 s)",
        ),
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


# ---- hostile input: every rejection is a ScenarioError naming file, line and field -----------


@pytest.mark.parametrize(
    ("text", "field", "line", "expect"),
    [
        ("name: x\ndescription: 2001-13-45\n", "description", 2, "a date or time (quote it"),
        ("name: x\ndescription: 2001-01-01\n", "description", 2, "a date or time"),
        ("name: x\nseed: !!int abc\n", "seed", 2, "cannot read 'abc' as an integer"),
        ("name: x\nseed: !!float zz\n", "seed", 2, "cannot read 'zz' as a number"),
        ("name: x\ndescription: !!binary '###'\n", "description", 2, "binary data"),
        ("name: x\n<<: 5\n", "", 2, "merge key"),
        ("name: x\nworld:\n  <<: {scene: study}\n", "world", 3, "merge key"),
        ("name: x\nmode: !!bool maybe\n", "mode", 2, "cannot read 'maybe' as true or false"),
        ("name: x\nseed: " + "9" * 5000 + "\n", "seed", 2, "at most 64 characters, got 5000"),
        ("name: x\npolicy_args: !!set {a, b}\n", "policy_args", 2, "a set"),
        ("name: x\ndescription: !custom thing\n", "description", 2, "the tag '!custom'"),
        ("name: x\npolicy_args: {1: a}\n", "policy_args", 2, "string keys"),
        ("name: 'x\n\n  '\n", "name", 1, "letters, digits"),
        ('name: "x\\n"\n', "name", 1, "letters, digits"),
        ("name: " + "a" * 5000 + "\n", "name", 1, "at most 100 characters, got 5000"),
        ("name: x\nfaults:\n  - {node: {kill: planner}}\n", "faults[0].node.kill", 3, "world | camera"),
        ("name: x\nrobot: {namespace: 'a b'}\n", "robot.namespace", 2, "expected a namespace"),
        ("name: x\nrobot: {namespace: 'scout/*'}\n", "robot.namespace", 2, "expected a namespace"),
        ("name: x\nrobot: {namespace: '/scout'}\n", "robot.namespace", 2, "expected a namespace"),
        ("name: x\nrobot: {namespace: '1robot'}\n", "robot.namespace", 2, "not starting with a digit"),
        ("name: x\nfaults:\n  - {link: {key: '**/**'}}\n", "faults[0].link.key", 3, "canon"),
        (
            "name: x\nfaults:\n  - {link: {key: 'scout//cmd_vel'}}\n",
            "faults[0].link.key",
            3,
            "key expression",
        ),
        ("name: x\nfaults:\n  - {link: {key: 'scout/cmd*'}}\n", "faults[0].link.key", 3, "key expression"),
        ("name: x\nfaults:\n  - {link: {key: 'a/$*b'}}\n", "faults[0].link.key", 3, "key expression"),
        ("name: x\nfaults:\n  - {link: {key: 'a?b'}}\n", "faults[0].link.key", 3, "key expression"),
    ],
)
def test_hostile_values_are_rejected_where_they_are(text, field, line, expect):
    e = _err(text)
    assert (e.field, e.line) == (field, line), str(e)
    assert expect in e.message, str(e)


def test_deep_nesting_and_recursive_aliases_are_rejected_not_recursed():
    deep_list = "name: x\ndescription: " + "[" * 400 + "]" * 400 + "\n"
    assert "nested deeper than 32" in _err(deep_list).message
    deep_map = "name: x\npolicy_args:\n" + "".join("  " * (i + 1) + f"k{i}:\n" for i in range(300))
    assert "nested deeper than 32" in _err(deep_map).message
    e = _err("name: x\npolicy: dvdp\npolicy_args: &a {ckpt: c, again: *a}\n")
    assert e.field == "policy_args.again" and "recursive alias" in e.message
    e = _err("name: x\nfaults: &f\n  - *f\n")
    assert e.field == "faults[0]" and "recursive alias" in e.message


def test_an_alias_bomb_is_refused_at_validation_not_expanded_in_the_run():
    lines = [
        "name: x",
        "policy: dvdp",
        "policy_args:",
        "  ckpt: c",
        "  l0: &l0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]",
    ]
    for i in range(1, 9):  # 10**9 values once expanded, 100 in the file
        lines.append(f"  l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 10)}]")
    e = _err("\n".join(lines) + "\n")
    assert "more than 20000 values once aliases are expanded" in e.message
    assert e.field.startswith("policy_args.l")
    # A few aliases that expand to little are fine (anchors are a YAML feature, not an attack).
    s = parse_scenario("name: x\nfaults:\n  - &slow {link: {key: k, delay_ms: 50}}\n  - *slow\n", "a.yaml")
    assert [f.params.delay_ms for f in s.faults] == [50.0, 50.0]


@pytest.mark.parametrize(
    ("args", "field", "expect"),
    [
        (
            "{standof_m: 0.5}",
            "policy_args.standof_m",
            "unknown key for policy expert (allowed here: standoff_m,",
        ),
        ("{standoff_m: fast}", "policy_args.standoff_m", "expected a finite number, got 'fast'"),
        ("{standoff_m: .nan}", "policy_args.standoff_m", "finite number"),
        ("{contact_offset_m: 0.3}", "policy_args.contact_offset_m", "set from the robot model"),
    ],
)
def test_expert_policy_args_are_checked_against_its_config(args, field, expect):
    e = _err(f"name: x\npolicy: expert\npolicy_args: {args}\n")
    assert e.field == field and e.line == 3 and expect in e.message, str(e)


def test_marker_policy_args_are_checked_against_its_config():
    e = _err("name: x\npolicy: marker\npolicy_args:\n  tag_id: 0\n  tag_sise_m: 0.2\n")
    assert (e.field, e.line) == ("policy_args.tag_sise_m", 5)
    assert "unknown key for policy marker" in e.message and "tag_size_m" in e.message
    e = _err("name: x\npolicy: marker\npolicy_args: {tag_id: 1.5}\n")
    assert e.field == "policy_args.tag_id" and "expected an integer" in e.message
    e = _err("name: x\npolicy: marker\npolicy_args: {use_depth: 1}\n")
    assert e.field == "policy_args.use_depth" and "true or false" in e.message
    s = parse_scenario("name: x\npolicy: marker\npolicy_args: {tag_id: 3, tag_size_m: 0.2}\n", "m.yaml")
    assert s.policy_args == {"tag_id": 3, "tag_size_m": 0.2}


def test_policy_args_of_every_policy_must_be_plain_and_small():
    e = _err("name: x\npolicy: dvdp\npolicy_args: {ckpt: 2024-01-01}\n")
    assert e.field == "policy_args.ckpt" and "date" in e.message
    e = _err("name: x\npolicy: dvdp\npolicy_args: {ckpt: !!binary aGVsbG8=}\n")
    assert e.field == "policy_args.ckpt" and "binary" in e.message
    e = _err("name: x\npolicy: dvdp\npolicy_args: {ckpt: c, weights: [.inf]}\n")
    assert e.field == "policy_args.weights[0]" and "finite" in e.message
    e = _err(f"name: x\npolicy: dvdp\npolicy_args: {{ckpt: {'c' * 20_000}}}\n")
    assert e.field == "policy_args" and "at most 16384" in e.message and "command line" in e.message
    # the expert ignores a learned policy's ckpt, so such a scenario also runs with --policy expert
    s = parse_scenario("name: x\npolicy: expert\npolicy_args: {ckpt: a.safetensors}\n", "e.yaml")
    assert s.policy_args == {"ckpt": "a.safetensors"}


def test_policy_override_rechecks_the_policy_args():
    s = parse_scenario("name: x\npolicy: expert\npolicy_args: {standoff_m: 0.5}\n", "o.yaml")
    assert s.with_overrides(policy="marker").policy_args == {"standoff_m": 0.5}  # marker has it too
    learned = parse_scenario("name: x\npolicy: dvdp\npolicy_args: {ckpt: c}\n", "d.yaml")
    assert learned.with_overrides(policy="expert").policy == "expert"  # the expert ignores ckpt
    with pytest.raises(ScenarioError) as ei:
        learned.with_overrides(policy="marker")
    assert ei.value.field == "policy_args.ckpt" and "with --policy marker" in ei.value.message


def test_files_are_bounded_before_they_are_read(tmp_path):
    big = tmp_path / "big.yaml"
    with big.open("wb") as f:  # sparse: instant to make, 50 MB to parse if it were read
        f.write(b"name: x\n")
        f.truncate(50 * 2**20)
    with pytest.raises(
        ScenarioError, match=r"big\.yaml: <file>: the file has 52428800 bytes; .* at most 1048576"
    ):
        load_scenario(big)
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario("/dev/zero")
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)  # no writer: an open without O_NONBLOCK would hang here
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(fifo)
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(tmp_path)
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(latin)
    with pytest.raises(ScenarioError, match="at most 1048576"):
        parse_scenario("name: x\n" + "#" * (2**20), "t.yaml")


def test_every_shipped_scenario_still_validates():
    from cosim.run.sweep import load_sweep

    sweeps = REPO / "scenarios" / "sweeps"
    files = sorted((REPO / "scenarios").rglob("*.yaml"))
    assert len(files) >= 10
    for f in files:
        # sweep files (not their base scenarios) are their own format, checked by their own parser
        if f.parent == sweeps:
            load_sweep(f)
        else:
            load_scenario(f)


def test_validate_command_exits_2_with_the_reason(tmp_path, capsys):
    from cosim.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nseed: !!int abc\n")
    assert main(["scenario", "validate", str(bad)]) == 2
    assert f"error: {bad}:2: seed: cannot read 'abc' as an integer" in capsys.readouterr().err
    assert main(["scenario", "validate", "/dev/zero"]) == 2
    assert "not a regular file" in capsys.readouterr().err
    good = tmp_path / "good.yaml"
    good.write_text("name: fine\n")
    assert main(["scenario", "validate", str(good)]) == 0


def test_suite_reports_a_bad_file_as_an_error_case_and_runs_the_others(tmp_path, monkeypatch):
    import types
    import xml.etree.ElementTree as ET

    import cosim.run.command
    from cosim.cli import main

    ran = []

    def fake_run(sc, **kwargs):
        ran.append(sc.name)
        return types.SimpleNamespace(scenario=sc.name, passed=True, wall_time_s=0.1, extra={}, episodes=[])

    monkeypatch.setattr(cosim.run.command, "run_scenario", fake_run)
    (tmp_path / "a_bad.yaml").write_text("name: bad\ndescription: 2001-13-45\n")
    (tmp_path / "b_bomb.yaml").write_text("name: bomb\npolicy_args: &a {x: *a}\n")
    (tmp_path / "c_good.yaml").write_text("name: good\n")
    junit = tmp_path / "junit.xml"
    rc = main(["suite", str(tmp_path), "--junit", str(junit), "--out", str(tmp_path / "runs")])
    assert rc == 2 and ran == ["good"]
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    assert set(cases) == {"a_bad", "b_bomb", "good"}
    assert "a date or time" in cases["a_bad"].find("error").get("message")
    assert "recursive alias" in cases["b_bomb"].find("error").get("message")
    assert cases["good"].find("error") is None and cases["good"].find("failure") is None


def test_scenario_format_doc_is_generated_from_the_code():
    from cosim.scenario import format_document

    assert (REPO / "docs" / "scenario_format.md").read_text() == format_document(), (
        "regenerate: python -m cosim.cli scenario reference > docs/scenario_format.md"
    )


def test_non_printable_characters_are_a_scenario_error():
    # PyYAML's reader refuses them while the loader is being built, before composing starts
    e = _err("name: x\ndescription: a\x00b\n")
    assert e.field == "" and "invalid YAML" in e.message and "special characters" in e.message


@pytest.mark.integration
def test_a_file_with_too_many_values_stops_while_composing():
    e = _err("name: x\nfaults:\n" + "  - 1\n" * 30_000)
    assert "more than 20000 values" in e.message and e.line is not None and e.line < 20_010
