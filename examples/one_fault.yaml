# A minimal scenario with one fault: the right wheel reads 3 % long from 2 s on (odometry drift).
# Run it: cosim run examples/one_fault.yaml     Check it: cosim scenario validate examples/one_fault.yaml
name: one_fault
description: One short expert approach with a wheel-scale odometry fault.
seed: 1
episodes: 1
world:
  scene: bedroom
  randomize: {textures: false, lighting: false, clutter: 0}
robot:
  start: {distance_m: [1.3, 1.3], bearing_deg: [0, 0], heading_deg: [0, 0]}
policy: expert
sensors:
  camera: {width: 160, height: 120, rate_hz: 5}
faults:
  - {at_s: 2.0, odometry: {wheel_scale_error_right: 0.03}}
pass:
  timeout_s: 40
