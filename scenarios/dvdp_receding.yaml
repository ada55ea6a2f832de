# dvdp_nominal with receding-horizon planning: the same starts (the dock in the camera's view,
# 1.5-4 m from the dock mouth), living room with clutter, no faults, the shipped checkpoint. While
# approaching, and while its current plan ends farther than 1.3 m away, the policy runs the network
# again every second on the newest frame in which it sees the dock's plates; each plan is placed at
# the odometry pose of its frame's time, so plans compose with odometry (policies/learned.py).
name: dvdp_nominal_receding
description: DVDP docking from starts with the dock in view, re-planning every second on the newest frame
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
policy_args: {replan_period_s: 1.0}
faults: []
pass:
  success_rate_min: 0.95
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 90
