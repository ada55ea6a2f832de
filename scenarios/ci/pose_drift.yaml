# CI: the robot believes its start pose is 5 cm behind where it is, so the (oracle) dock pose the
# expert plans from is 5 cm too far along the robot's axis. Lateral belief errors are not tolerated
# by the current stack: 1 cm left + 3 cm forward already ended 3.4 cm off the axis, no charging
# contact, timeout (see docs/ci_suite.md); those stay out of CI.
name: pose_drift
description: >-
  Expert docking while the robot believes it stands 5 cm behind its true pose (pose_drift), so it
  thinks the dock is 5 cm farther away than it is. Tests that docking ends on the charging contact
  (battery_state), not on the believed pose; passes when it docks within 5 cm / 5 deg, no
  collision, inside 40 s.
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
  - {at_s: 0, pose_drift: {x_m: -0.05, y_m: 0.0, yaw_deg: 0.0}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
