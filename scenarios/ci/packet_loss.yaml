# CI: velocity commands lost on the way to the base.
name: packet_loss
description: >-
  Expert docking with 20 % of scout/cmd_vel samples dropped. The controller publishes at 25 Hz and
  the base holds the last command for up to 0.5 s, so this must not change the outcome.
seed: 0
episodes: 1
mode: lockstep
world:
  scene: living_room
  randomize: {textures: true, lighting: true, clutter: 2}
robot:
  start:
    distance_m: [1.2, 2.0]
    bearing_deg: [-30, 30]
    heading_deg: [-30, 30]
policy: expert
sensors:
  camera: {width: 160, height: 120, rate_hz: 5}
faults:
  - {at_s: 0, link: {key: scout/cmd_vel, drop: 0.2}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
