# CI: the controller process is SIGKILLed 4 s into the approach and restarted by the launcher.
#
# The current stack cannot recover (measured, see docs/ci_suite.md): the restarted controller
# starts idle and never sees the docking start request again (the world publishes
# scout/dock/start once, 0.3 s into the episode; ControllerNode only starts on a new request_id),
# so the robot stays where the base watchdog stopped it (0.5 s after the last cmd_vel) until the
# timeout. The pass format has no way to say "must fail safely with node_died:controller", so the
# suite case accepts a failed episode (success_rate_min: 0) and only proves that the run with a
# kill and a restart completes and is scored; tests/test_ci_harsh.py
# (test_controller_crash_is_safe_and_named) asserts what must hold: failure
# node_died:controller, no collision, the base stopped (path length well short of the dock).
# The recovery this should reach is known_failing/controller_crash_recovery.yaml.
name: controller_crash
description: >-
  Controller killed (SIGKILL) 4 s into an expert approach and restarted 0.5 s later. The stack
  does not resume docking after the restart, so this case passes on a safe, diagnosed failure:
  the report must name node_died:controller, with no collision (checked by
  tests/test_ci_harsh.py; success_rate_min is 0 because the pass format cannot express it).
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
  success_rate_min: 0.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 12
