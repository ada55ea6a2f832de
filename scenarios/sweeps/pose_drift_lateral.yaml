# The robot believes its start pose is shifted sideways (left, in its start frame).
name: pose_drift_lateral
description: Lateral offset between believed and true start pose
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.pose_drift.y_m
    values: [0.0, 0.02, 0.05, 0.1, 0.2, 0.4]
