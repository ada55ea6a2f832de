# The robot believes it is ahead of where it is (the CI harsh test: +5 cm stops short).
name: pose_drift_forward
description: Forward offset between believed and true start pose
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.pose_drift.x_m
    values: [0.0, 0.02, 0.05, 0.1, 0.2, 0.4]
