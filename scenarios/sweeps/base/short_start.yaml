# Base of the sweeps in scenarios/sweeps: the CI suite's short start (1.2-2.0 m, bearing and
# heading within 30 deg, so the dock is in view), the living room with some clutter, a camera the
# marker baseline can read (480x360 at 10 Hz, as the camera-fault CI scenarios), no fault. Each
# sweep adds the fault it varies.
name: sweep_base
description: Short start with the dock in view, no fault; the sweeps add the fault they vary
seed: 0
episodes: 4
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
  camera: {width: 480, height: 360, rate_hz: 10}
faults: []
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
