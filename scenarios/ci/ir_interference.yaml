# CI: the paper's purple infrared tint on the colour image plus IR-interference depth dropouts,
# marker baseline. Measured: docks (1.8 cm). No harsher version fails it reliably: full tint with
# all depth dropped still docks (the marker falls back to the colour-only pose); see the
# docstring of tests/test_ci_harsh.py for what was tried.
name: ir_interference
description: >-
  Marker docking with a strong purple infrared tint on the colour imager (sunlight through a
  window) and 10 % depth pixels lost to IR interference. Tests tag detection under a colour cast
  and the depth refinement on a thinned depth image.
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
  - {at_s: 0, lighting: {ir_tint: 0.6}}
  - {at_s: 0, depth: {dropout: 0.1}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
