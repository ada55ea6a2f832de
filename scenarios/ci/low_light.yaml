# CI: the marker (AprilTag) baseline in a dark room (all lights and the headlight at 25 %).
# Measured: docks (multi-process, 480x360 @ 10 Hz). Harsher version (tests/test_ci_harsh.py):
# intensity 0.02, where the tag is no longer detected.
name: low_light
description: >-
  Marker docking with the room lights at 25 % (a dim evening room). Tests tag detection on dark,
  noisy frames; passes when it docks within 5 cm / 5 deg, without collision, inside 40 s.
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
faults:
  - {at_s: 0, lighting: {intensity: 0.25}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
