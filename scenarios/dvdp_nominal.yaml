# The learned policy docking from the dataset's start distribution: the dock in the camera's view
# (1.5-4 m from the dock mouth, within 60 deg of its axis, heading within 30 deg of facing it),
# living room with clutter, no faults. `policy: dvdp` without policy_args runs the shipped
# checkpoint (models/dvdp_compact.safetensors, model card in models/README.md) as the policy does
# by default: re-planning every second on the newest frame that shows the dock while the plan ends
# farther than 1.3 m away (policies/learned.py); scenarios/dvdp_single_shot.yaml plans once, as
# in the paper.
name: dvdp_nominal
description: DVDP docking in the living room from starts with the dock in view, re-planning while approaching, no faults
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
faults: []
pass:
  success_rate_min: 0.95
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 90
