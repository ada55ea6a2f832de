# Known failing: a box right across the planned path (40 % of the start-to-dock line; for seed 0
# at world (1.97, -0.63), 0.27 m from the VPG path's centre line, inside the footprint).
# Measured on the stack of commit f431c94: the robot turns onto the path, stops in front of the
# box and stands there for the whole 50 s (phase approach, 50 plans: the expert re-plans every
# 1 s, VPG ignores obstacles, DWA never finds a way round and the docking state machine never
# declares "blocked"/collision_risk, so no back-off or retry), timeout, no collision.
# The same happened with a 0.25 m box at 50 % of the line under LiDAR dropout.
name: obstacle_blocking
description: >-
  Expert docking with a 0.3 m box right across the planned path (40 % of the start-to-dock
  line). Passes once the stack drives around (or backs off and re-plans around) such a box.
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
  - {at_s: 0, obstacle: {shape: box, size_m: [0.3, 0.3, 0.5], path_fraction: 0.4}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 50
