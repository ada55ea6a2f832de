# CI: the outdoor scene (paving, sun, no walls) with light wheel slip on the ground.
name: yard_outdoor
description: >-
  Expert docking in the yard scene with occasional wheel slip bursts (grass/gravel). Tests the
  outdoor scene end to end and odometry slip on the way.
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
faults:
  - {at_s: 0, odometry: {slip_rate_hz: 0.5, slip_fraction: 0.4}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
