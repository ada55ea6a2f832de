# CI: a box beside the final straight approach to the dock: dock frame (0.5, 0.55), i.e. 0.5 m out
# of the dock face and 0.55 m to its side; with this seed's start (dock frame (1.63, 0.74)) it is
# 0.68 m from the diagonal leg of the VPG path and leaves 13.5 cm between the box and the robot's
# footprint on the final leg (DWA clearance margin 3 cm, soft clearance 0.35 m).
# Boxes closer to the path stall the current stack (measured, docs/ci_suite.md): a 0.3 m box
# 0.5 m from the path's centre line (6 cm from the footprint) and one across the path
# (known_failing/obstacle_blocking.yaml) both left the robot standing at its start until timeout.
name: obstacle_on_path
description: >-
  Expert docking with a 0.25 m box beside the final approach (0.5 m out of the dock face, 0.55 m
  to the side; 13.5 cm from the footprint as the robot passes). Tests that DWA drives past a close
  obstacle without stalling or touching it; passes when it docks within 5 cm / 5 deg, without
  collision, inside 50 s.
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
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 50
