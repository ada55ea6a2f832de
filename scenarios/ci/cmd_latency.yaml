# CI: latency and jitter on the velocity commands (controller -> base).
name: cmd_latency
description: >-
  Expert docking with 60 ms delay plus up to 40 ms jitter on scout/cmd_vel (a congested Wi-Fi
  link or a slow bridge). Tests that DWA and the docking state machine tolerate command latency.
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
  - {at_s: 0, link: {key: scout/cmd_vel, delay_ms: 60, jitter_ms: 40}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
