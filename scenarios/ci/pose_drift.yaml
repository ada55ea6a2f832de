# CI: the robot believes its start pose is a little off (the oracle dock pose is seen through it).
name: pose_drift
description: >-
  Expert docking while the robot's belief of its pose is off by 3 cm forward and 1 cm left
  (pose_drift). Tests that contact-guided final docking absorbs a small localization error.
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
  - {at_s: 0, pose_drift: {x_m: 0.03, y_m: 0.01, yaw_deg: 0.0}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
