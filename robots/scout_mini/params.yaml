# SCOUT Mini physical parameters. Every number carries its source; `verified: false` marks
# values that could not be confirmed from a public specification and are engineering estimates.
# Frames: base_link x forward, y left, z up, origin on the ground plane below the centre of the
# wheelbase (docs/internals.md). Lengths in metres, masses in kg, angles in rad, times in s.
#
# Sources:
#   [WR]   Weston Robot docs, robot/ugv/scout-mini.md (github.com/westonrobot/docs): size 612x580x245 mm,
#          min ground clearance 115 mm, max speed 3 m/s, weight 22.5-23.5 kg, BLDC gear ratio 1:4.3.
#   [MAN]  AgileX SCOUT MINI User Manual v1.0/v2.0 (AgileX Robotics, 2019/2020): same size/clearance figures;
#          CAN command frames have a 500 ms receive timeout.
#   [XACRO] agilexrobotics ugv_sim / scout_description scout_mini.xacro: wheelbase 0.463951,
#          track 0.416503 (its 0.16459 m wheel radius and 60 kg are copied from SCOUT 2.0 and are wrong).
#   [D455] Intel RealSense D400 series datasheet: stereo baseline 95 mm, RGB FOV 90 x 65 deg,
#          depth FOV 87 x 58 deg.
#   [MID360] Livox MID-360 user manual: body 65 x 65 x 60 mm, IMU offset in livox_frame
#          (11.0, 23.29, -44.12) mm.
#   [SIM]  measured in this simulation (command given beside the value).
body:
  length_m: {value: 0.612, source: "[WR], [MAN]", verified: true}
  width_m: {value: 0.580, source: "[WR], [MAN] (overall, wheels included)", verified: true}
  height_m: {value: 0.245, source: "[WR], [MAN] (overall height of the bare base)", verified: true}
  ground_clearance_m: {value: 0.115, source: "[WR], [MAN] minimum ground clearance", verified: true}
  mass_kg: {value: 23.0, source: "[WR] 22.5-23.5 kg, midpoint", verified: true}
wheels:
  wheelbase_m: {value: 0.463951, source: "[XACRO]; about 0.464 nominal", verified: true}
  track_m: {value: 0.416503, source: "[XACRO] left-right wheel centre distance; fits 580 mm width with ~90 mm tyres", verified: false}
  radius_m: {value: 0.0875, source: "estimate: 175 mm tyre from photographs/proportions (tyre top below the 245 mm body height); the xacro's 0.16459 is SCOUT 2.0's", verified: false}
  width_m: {value: 0.09, source: "estimate from photographs", verified: false}
  mass_kg: {value: 1.2, source: "estimate (tyre + hub + share of gearbox); included in the 23 kg total", verified: false}
  friction: {value: 0.9, source: "typical rubber on indoor floor/concrete (0.6-1.0)", verified: false}
  solref_timeconst_s: {value: 0.08, source: "tuning: soft pneumatic-like tyre; stiffer tyres chatter (wheels leave the floor) in skid turns", verified: false}
  solref_dampratio: {value: 2.0, source: "tuning, as above", verified: false}
  static_deflection_m: {value: 0.016, source: "[SIM] settle depth of the soft tyre under 23 kg; the sphere is half of it larger and the centre half of it lower, so the loaded rolling radius is radius_m", verified: false}
  armature_kgm2: {value: 0.005, source: "estimate of reflected rotor inertia through the 1:4.3 gearbox", verified: false}
motion:
  max_linear_speed_mps: {value: 3.0, source: "[WR], [MAN]", verified: true}
  max_angular_speed_radps: {value: 2.5, source: "recalled from the ugv_sdk SCOUT Mini limits (about 2.5 rad/s); not re-checked", verified: false}
  max_linear_accel_mps2: {value: 1.5, source: "estimate: AgileX publishes no acceleration limit", verified: false}
  max_angular_accel_radps2: {value: 4.0, source: "estimate: AgileX publishes no acceleration limit", verified: false}
  wheel_torque_limit_nm: {value: 8.0, source: "estimate: enough to skid-turn 23 kg at mu 0.9 (needs ~3 N m per wheel)", verified: false}
  wheel_velocity_gain_nms: {value: 20.0, source: "tuning value of the simulated wheel speed loop (not a hardware number)", verified: false}
  gear_ratio: {value: 4.3, source: "[WR] BLDC gear ratio 1:4.3", verified: true}
  encoder_ticks_per_wheel_rev: {value: 4096, source: "estimate; the real base reports odometry in mm (0x311), resolution unknown", verified: false}
  watchdog_s: {value: 0.5, source: "[MAN] 500 ms receive timeout of motion command frames", verified: true}
skid:
  # Effective track / geometric track for an in-place turn on flat floor: the wheel-speed difference
  # needed for a yaw rate is this many times the geometric one. Measured with
  # `python -c "from cosim.sim.world import measure_effective_track_factor as m; print(m())"`.
  effective_track_factor: {value: 2.08, source: "[SIM] in-place turn, wheels +-2.4 rad/s (what a 1 rad/s cmd gives), flat floor, mu 0.9; 2.23 at +-6 rad/s", verified: false}
  # Track the emulated base firmware uses to turn (v, w) into wheel speeds. 1.0 = geometric track,
  # as a firmware that does not know the floor; the robot then turns slower than commanded, by
  # 1 / effective_track_factor, exactly as a real skid-steer base does.
  cmd_track_factor: {value: 2.08, source: "choice: firmware compensates the measured effective track (so the commanded yaw rate is achieved on this floor; chosen so closed loops are not dominated by a 2x turn-rate error)", verified: false}
  # Track the wheel odometry uses (raw encoder odometry, geometric): rotation is over-reported.
  odom_track_factor: {value: 1.9, source: "choice: odometry calibrated with a slightly wrong track (a typical hand calibration); rotation is over-reported by ~9 % when skidding, which the EKF corrects with the gyro", verified: false}
sensors:
  d455_x_m: {value: 0.29, source: "estimate: front of the top plate, lens just behind the bumper line", verified: false}
  d455_y_m: {value: 0.0, source: "estimate: centred", verified: false}
  d455_z_m: {value: 0.30, source: "estimate: on a bracket ~55 mm above the 245 mm top", verified: false}
  d455_pitch_rad: {value: 0.0, source: "estimate: level, facing forward", verified: false}
  d455_color_fovy_deg: {value: 65.0, source: "[D455] RGB vertical FOV", verified: true}
  d455_baseline_m: {value: 0.095, source: "[D455] stereo baseline", verified: true}
  d455_depth_offset_y_m: {value: 0.0475, source: "estimate: left IR imager half a baseline left of the module centre", verified: false}
  mid360_x_m: {value: 0.10, source: "estimate: on the top plate ahead of centre", verified: false}
  mid360_y_m: {value: 0.0, source: "estimate", verified: false}
  mid360_z_m: {value: 0.31, source: "estimate: 245 mm top + mount + optical centre of the 60 mm body", verified: false}
  imu_offset_x_m: {value: 0.011, source: "[MID360] IMU offset in livox_frame", verified: false}
  imu_offset_y_m: {value: 0.02329, source: "[MID360] IMU offset in livox_frame", verified: false}
  imu_offset_z_m: {value: -0.04412, source: "[MID360] IMU offset in livox_frame", verified: false}
charging:
  # Charging plates on the front bumper (the camera faces the dock while docking, as in the paper).
  contact_x_m: {value: 0.316, source: "design: plates stand 10 mm proud of the 306 mm half-length", verified: false}
  contact_y_m: {value: 0.06, source: "design: plates 120 mm apart", verified: false}
  contact_z_m: {value: 0.16, source: "design: mid-height of the bumper", verified: false}
  contact_half_size_m: {value: 0.02, source: "design: 40 x 40 mm plates, 4 mm thick", verified: false}
