# CI: the baseline every other CI scenario is compared with.
name: nominal
description: >-
  Nominal docking in the living room with the expert policy and no faults, from a short start
  (1.2-2.0 m, bearing within 30 deg, heading within 30 deg). Tests the whole process graph end to
  end; passes when the one episode docks within 5 cm / 5 deg, without collision, inside 40 s.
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
faults: []
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
