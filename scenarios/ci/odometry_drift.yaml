# CI: wheel odometry that is wrong in scale, drifts and slips.
name: odometry_drift
description: >-
  Expert docking with 3 % wheel scale error, a small position/yaw random walk
  and slip bursts on the wheel odometry. Tests the EKF (gyro fusion) and the expert's closed loop.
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
  - {at_s: 0, odometry: {wheel_scale_error: 0.03, drift_xy_m_sqrt_s: 0.002, drift_yaw_deg_sqrt_s: 0.1, slip_rate_hz: 0.2, slip_fraction: 0.2}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
