# Hardware profile of the AgileX SCOUT Mini base as the bridge's CAN driver sees it.
# Protocol: AgileX CAN protocol v2 (firmware since late 2020), standard 11-bit ids, 8-byte frames,
# big-endian signed integers. Sources: AgileX SCOUT MINI user manual (CAN protocol chapter) and
# westonrobot/ugv_sdk agilex_protocol_v2.h. Ids marked `verified: false` were recalled from ugv_sdk and
# not re-checked against the header in this session.
can:
  interface: can0
  bitrate: 500000                 # manual + ugv_sdk setup scripts: "ip link set can0 up type can bitrate 500000"
  ids:
    motion_command: {id: 0x111, period_s: 0.02, verified: true}     # int16 linear mm/s, int16 angular mrad/s
    light_command: {id: 0x121, verified: true}
    control_mode_select: {id: 0x421, verified: false}               # byte0 0x01 = CAN command mode
    system_state: {id: 0x211, verified: true}
    motion_state: {id: 0x221, verified: false}                      # reported linear/angular velocity
    rc_state: {id: 0x241, verified: false}
    actuator_hs_state: {ids: [0x251, 0x252, 0x253, 0x254], verified: false}
    actuator_ls_state: {ids: [0x261, 0x262, 0x263, 0x264], verified: false}
    odometry: {id: 0x311, verified: false}                          # int32 left/right wheel distance, mm
    error_clear: {id: 0x441, verified: false}
limits:
  max_linear_speed_mps: 3.0       # Weston Robot / AgileX specification
  max_angular_speed_radps: 2.5    # unverified (see params.yaml)
  watchdog_s: 0.5                 # motion command receive timeout: the base stops if 0x111 is silent for 500 ms
