# CI: a box on the dock's approach axis, 1.6 m out, beside the VPG path of this seed's start
# (dock frame (1.63, 0.74), 1.79 m out): 0.5 m from the path's centre line, 6 cm of clearance
# from the footprint. A box right across the path (path_fraction 0.4) is in known_failing/.
name: obstacle_on_path
description: >-
  Expert docking with a 0.3 m box on the dock's axis 1.63 m out, 6 cm from the robot's footprint
  where the planned path passes it. Tests that DWA passes close obstacles without stalling or
  touching them; passes when it docks within 5 cm / 5 deg, without collision, inside 50 s.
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
  - {at_s: 0, obstacle: {shape: box, size_m: [0.3, 0.3, 0.5], x_m: 1.63, y_m: 0.02}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 50
