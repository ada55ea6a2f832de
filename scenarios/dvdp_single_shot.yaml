# dvdp_nominal planned the paper's way: one RGB-D frame at the docking request, one path, driven
# to the end (`replan_period_s: 0`). The same starts (the dock in the camera's view, 1.5-4 m from
# the dock mouth), living room with clutter, no faults, the shipped checkpoint; the policy's
# default re-plans while approaching (scenarios/dvdp_nominal.yaml). Figures: models/README.md.
name: dvdp_single_shot
description: DVDP docking from starts with the dock in view, one frame and one path as in the paper
seed: 0
episodes: 20
mode: lockstep
world:
  scene: living_room
  randomize: {textures: true, lighting: true, clutter: 4}
robot:
  start:
    distance_m: [1.5, 4.0]
    bearing_deg: [-60, 60]
    heading_deg: [-30, 30]
policy: dvdp
policy_args: {replan_period_s: 0}
faults: []
pass:
  success_rate_min: 0.95
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 90
