# Known failing: what controller_crash should reach, a controller restart that resumes docking.
# Measured on the stack of commit f431c94: the restarted controller stays idle (it never sees
# scout/dock/start again), the base watchdog stops the robot at t=4.5 s, timeout after 40 s,
# failure node_died:controller, final error 0.98 m, no collision. Needs either the world (or a
# docking action client) to re-send the start request, or the controller to resume from
# dock/status / a persisted request.
name: controller_crash_recovery
description: >-
  Same as ci/controller_crash but requiring the docking to succeed after the restart.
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
