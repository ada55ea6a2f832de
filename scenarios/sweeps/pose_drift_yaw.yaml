# The robot believes its start heading is rotated.
name: pose_drift_yaw
description: Yaw offset between believed and true start pose
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.pose_drift.yaw_deg
    values: [0.0, 1.0, 2.0, 5.0, 10.0, 20.0]
