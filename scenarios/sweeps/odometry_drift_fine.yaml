# The low end of the odometry drift stress test in finer steps: the stress test's first non-zero
# value (scale 0.05, bias 2 deg/s) already fails the expert and the marker baseline, and the CI scenario passes the
# expert with scale 0.03 plus a small random walk.
name: odometry_drift_fine
description: Wheel-odometry scale and yaw-rate bias errors, together, in fine steps up to 0.04 and 1.5 deg/s
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
threshold: 0.9
combine: zip
parameters:
  - field: faults.odometry.wheel_scale_error
    values: [0.0, 0.01, 0.02, 0.03, 0.04]
  - field: faults.odometry.yaw_rate_bias_dps
    values: [0.0, 0.5, 1.0, 1.25, 1.5]
