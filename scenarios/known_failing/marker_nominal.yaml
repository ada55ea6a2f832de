# Known failing (measured on the stack of commit f431c94 plus the working tree at the time, see docs/ci_suite.md): the
# `marker` policy does not dock even without any fault, so no camera-fault scenario can pass yet.
# marker_nominal.yaml (this folder, no faults) from 1.79 m, bearing ~7 deg, heading ~5 deg:
#   480x360 @ 10 Hz: timeout after 40 s, 181 plans, stuck 1.1-1.2 m from the dock mouth
#     (re-plans whenever the filtered tag pose moves > 3 cm / 2 deg; each re-plan restarts the
#     tracking), then final_alignment -> lost_dock ("dock not seen for 3 s"), final error 0.82 m;
#   424x240 @ 10 Hz: timeout, 300 plans, robot moved 0.45 m in 40 s;
#   320x240: tag (16 px) never detected, no_plan after 10 s;
#   480x360 with policy_args {freeze_distance_m: 3.0} (one plan): reaches 4 cm short of the docked
#     pose with 6 deg heading error, then lost_dock in final_alignment (the tag leaves the
#     D455's view in the last decimetres), twice, failed lost_dock.
# Move it to scenarios/ci/ once marker_nominal passes.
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
