# The README's main job: dock in the living room from anywhere in front of the dock.
# Uses the `expert` policy until a trained DVDP checkpoint lands (then: policy: dvdp,
# policy_args: {ckpt: ...}). Thresholds are the seed paper's (FDPE < 0.05 m, FDOE < 5 deg).
name: nominal
description: Nominal docking in the living room, expert policy, no faults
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
    heading_deg: [-180, 180]
policy: expert
faults: []
pass:
  success_rate_min: 0.95
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 90
