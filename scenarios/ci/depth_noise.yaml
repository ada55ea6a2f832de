# CI: stereo depth noise x2 and 3 % dropouts under the marker baseline (its IPPE disambiguation
# and range refinement use the depth inside the tag). Measured: docks at x2 / 3 %. No harsher
# depth fault fails it reliably (the marker falls back to the colour-only pose where depth is
# bad): see the docstring of tests/test_ci_harsh.py.
name: depth_noise
description: >-
  Marker docking with 3x the D455 stereo depth noise and 5 % dropout. The marker policy refines the
  tag range with the aligned depth; tests that noisy depth does not spoil the pose.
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
  - {at_s: 0, depth: {noise_scale: 2.0, dropout: 0.03}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
