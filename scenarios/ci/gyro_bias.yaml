# CI: a gyro z bias on the MID-360 IMU, which the EKF fuses for yaw.
name: gyro_bias
description: >-
  Expert docking with a 1 deg/s gyro z bias from 1 s on. Tests that the EKF's yaw, and so plan
  tracking between the expert's 1 s re-plans, stays good enough to dock.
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
  - {at_s: 1.0, imu: {gyro_bias_dps: [0, 0, 1.0]}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
