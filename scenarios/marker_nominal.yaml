# The marker (AprilTag) baseline with no fault, short nearly head-on start (480x360 @ 10 Hz).
# Measured: docks, 2.1 cm / 1.3 deg (multi-process). The camera-fault CI scenarios build on it.
name: marker_nominal
description: >-
  The marker (AprilTag) baseline with no fault, from a short, nearly head-on start. The reference
  for the camera-fault scenarios below.
seed: 0
episodes: 1
mode: lockstep
world:
  scene: living_room
  randomize: {textures: true, lighting: true, clutter: 2}
robot:
  start:
    distance_m: [1.2, 1.8]
    bearing_deg: [-15, 15]
    heading_deg: [-10, 10]
policy: marker
sensors:
  camera: {width: 480, height: 360, rate_hz: 10}
faults: []
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
