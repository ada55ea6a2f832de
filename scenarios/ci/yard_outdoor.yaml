# CI: the outdoor scene (sun, open ground) end to end. With wheel slip bursts added
# (slip_rate_hz 0.5, slip_fraction 0.4) the robot docked geometrically (2.7 cm, 0.1 deg) but hit
# the charging plates faster than the 0.1 m/s bump limit: 2 collisions (dock_contact_l/r), fail.
# That is the harsher version in tests/test_ci_harsh.py (test_slip_fails_yard).
name: yard_outdoor
description: >-
  Expert docking in the yard scene (outdoor lighting and ground, no walls) from a short start.
  Tests the outdoor scene end to end; passes when it docks within 5 cm / 5 deg, without collision,
  inside 40 s.
seed: 0
episodes: 1
mode: lockstep
world:
  scene: yard
  randomize: {textures: true, lighting: true, clutter: 2}
robot:
  start:
    distance_m: [1.2, 2.0]
    bearing_deg: [-30, 30]
    heading_deg: [-30, 30]
policy: expert
sensors:
  camera: {width: 160, height: 120, rate_hz: 5}
faults: []
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
