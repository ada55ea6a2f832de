# The odometry drift stress test: wheel-odometry scale error and yaw-rate bias grow together, from
# none to where every policy fails (the largest scale the format allows is 0.5). The EKF fuses the
# gyro, so the yaw-rate bias is mostly corrected; the scale error stretches every distance driven.
name: odometry_drift
description: Wheel-odometry scale and yaw-rate bias errors, together, up to where every policy fails
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
threshold: 0.9
combine: zip
parameters:
  - field: faults.odometry.wheel_scale_error
    values: [0.0, 0.05, 0.1, 0.2, 0.3, 0.45]
  - field: faults.odometry.yaw_rate_bias_dps
    values: [0.0, 2.0, 5.0, 10.0, 30.0, 60.0]
