# CI: the controller process is SIGKILLed 4 s into the approach and restarted by the launcher.
# The base stops on its 0.5 s watchdog; the restarted controller comes up idle (a fresh docking
# server without the goal), the mission layer (world) sees the idle status and re-sends the
# docking request (as a Nav2 client re-sends an aborted goal), and docking completes.
# Harsher version (tests/test_ci_harsh.py): the same kill without a restart fails with
# node_died:controller, safely (no collision, base stopped).
name: controller_crash
description: >-
  Controller killed (SIGKILL) 4 s into an expert approach and restarted 0.5 s later; the mission
  re-requests docking and the robot must still dock.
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
  - {at_s: 4.0, node: {kill: controller, restart: true, restart_delay_s: 0.5}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
