# CI: starts off the dock axis, facing away from it (the expert's VPG turns in place first).
name: wide_start
description: >-
  Expert docking from a wide start: 1.6-2.2 m, bearing within 60 deg of the dock axis, heading
  within 120 deg of facing the dock. Tests VPG planning with large turns and DWA tracking of them.
seed: 0
episodes: 1
mode: lockstep
world:
  scene: living_room
  randomize: {textures: true, lighting: true, clutter: 2}
robot:
  start:
    distance_m: [1.6, 2.2]
    bearing_deg: [-60, 60]
    heading_deg: [-120, 120]
policy: expert
sensors:
  camera: {width: 160, height: 120, rate_hz: 5}
faults: []
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 50
