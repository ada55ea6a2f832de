# CI: the LiDAR loses half its points and 30 % of its frames while the obstacle_on_path box stands
# beside the final approach (dock frame (0.5, 0.55), 13.5 cm from the footprint as it passes).
name: lidar_dropout
description: >-
  Expert docking past a 0.25 m box beside the final approach while the MID-360 drops 50 % of its
  points and 30 % of its frames. Tests that the controller's LiDAR staleness limits (stop after
  0.5 s, fail after 2 s) ride out dropped frames and DWA keeps its clearance on a thinned cloud.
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
  - {at_s: 0, obstacle: {shape: box, size_m: [0.25, 0.25, 0.5], x_m: 0.5, y_m: 0.55}}
  - {at_s: 0, lidar: {dropout: 0.5, frame_drop: 0.3}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 50
