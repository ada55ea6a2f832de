# The README's main job: dock in the living room from anywhere in front of the dock, any heading,
# with the learned policy (DVDP, the shipped checkpoint; the robot first turns until it sees the
# dock). The privileged expert on the same starts: `cosim run scenarios/nominal.yaml --policy
# expert`. Thresholds are the seed paper's (FDPE < 0.05 m, FDOE < 5 deg).
name: nominal
description: Nominal docking in the living room, learned policy (DVDP), no faults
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
policy: dvdp
faults: []
pass:
  success_rate_min: 0.95
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 90
