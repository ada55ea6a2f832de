# Known failing (measured): the occluder stands in the docking corridor, 0.4 m in front of the
# dock; the LiDAR sees it and the DWA refuses to drive through it (final_alignment timeout, then
# back-off), with covers 0.25 (lost_dock, 45 deg off) and with covers 0.12 (timeout, 0.68 m short).
# An occluder that hides the tag from the start view but leaves the corridor free needs the
# occlusion fault to place it off the corridor (cosim/faults.py), or a policy that re-detects
# after passing it. Not in CI until then.
# Also tried off the corridor (start bearing 25-35 deg, occluder 1.1 m out along the camera's
# ray, left or right): lost_dock - turning toward the virtual point takes the tag out of view
# for more than 3 s, the marker baseline's wide-bearing limit.
name: occluded_dock
description: >-
  Marker docking with the left 25 % of the dock face hidden by an occluder 0.4 m in front of it
  (the tag in the face centre stays visible). Tests that a partial occlusion does not break
  detection or the approach.
seed: 0
episodes: 1
mode: lockstep
world:
  scene: living_room
  randomize: {textures: true, lighting: true, clutter: 2}
robot:
  start:
    distance_m: [1.2, 1.8]
    bearing_deg: [-15, 15]
    heading_deg: [-10, 10]
policy: marker
sensors:
  camera: {width: 480, height: 360, rate_hz: 10}
faults:
  - {at_s: 0, occlusion: {covers: 0.25, side: left, distance_m: 0.4, height_m: 0.6}}
pass:
  success_rate_min: 1.0
  final_position_error_m: 0.05
  final_heading_error_deg: 5
  timeout_s: 40
