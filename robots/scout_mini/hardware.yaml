# Hardware profile of the AgileX SCOUT Mini base as the bridge's CAN driver sees it.
# Protocol: AgileX CAN protocol v2 (firmware since late 2020), standard 11-bit ids, 8-byte frames,
# big-endian ("Motorola") integers. Sources:
#   [HDR]  westonrobot/ugv_sdk src/protocol_v2/agilex_protocol_v2.h (ids and frame structs; the
#          struct16_t/struct32_t members are high byte first, i.e. big-endian on the wire)
#   [PAR]  westonrobot/ugv_sdk src/protocol_v2/agilex_msg_parser_v2.c (scales: velocities x1000,
#          battery voltage x10, odometer int32 unscaled)
#   [TYP]  westonrobot/ugv_sdk include/ugv_sdk/details/interface/agilex_types.h (enums)
#   [BASE] westonrobot/ugv_sdk AgilexBase::EnableCommandedMode(): sends 0x421 with mode CONTROL_MODE_CAN
#   [MAN]  AgileX SCOUT MINI user manual (CAN chapter): 500 kbit/s, 500 ms command receive timeout,
#          remote control has priority over CAN commands when the transmitter is on.
# `verified: true` = checked against the named ugv_sdk source (read, not run on a robot);
# `verified: false` = not confirmed there; check on the robot (docs/hardware.md, "Bench checks")
# before relying on it.
can:
  interface: can0
  bitrate: 500000                 # [MAN] + ugv_sdk setup scripts: "ip link set can0 up type can bitrate 500000"
  ids:
    motion_command: {id: 0x111, period_s: 0.02, verified: true}     # [HDR]; 50 Hz as ugv_sdk's command thread
    light_command: {id: 0x121, verified: true}                      # [HDR]
    control_mode_select: {id: 0x421, verified: true}                # [HDR] CTRL_MODE_CONFIG; byte0 0x01 = CAN mode [BASE]
    system_state: {id: 0x211, verified: true}                       # [HDR]
    motion_state: {id: 0x221, verified: true}                       # [HDR] reported linear/angular velocity
    light_state: {id: 0x231, verified: true}                        # [HDR]
    rc_state: {id: 0x241, verified: true}                           # [HDR]
    actuator_hs_state: {ids: [0x251, 0x252, 0x253, 0x254], verified: true}   # [HDR] rpm, current, pulse count
    actuator_ls_state: {ids: [0x261, 0x262, 0x263, 0x264], verified: true}   # [HDR] voltages, temperatures
    odometry: {id: 0x311, verified: true}                           # [HDR] int32 left/right wheel odometer
    bms_basic: {id: 0x361, verified: true}                          # [HDR] CAN_MSG_BMS_BASIC_ID (bases with a BMS)
    error_clear: {id: 0x441, verified: true}                        # [HDR] STATE_RESET_CONFIG, byte0 = error clear code
  # Byte layouts (b0..b7), as encoded/decoded by bridge/hardware/scout_can.py.
  frames:
    motion_command:     # [HDR] MotionCommandFrame, [PAR] EncodeCanFrameV2
      layout: "b0-1 int16 linear mm/s | b2-3 int16 angular 0.001 rad/s | b4-5 int16 lateral | b6-7 int16 steering"
      notes: "lateral and steering are 0 for the skid-steer SCOUT Mini; no count/checksum byte in v2 CAN"
      verified: true
    control_mode_select:  # [HDR] ControlModeConfigFrame
      layout: "b0 uint8 mode (0x00 RC/standby, 0x01 CAN, 0x02 UART) | b1-7 reserved 0"
      notes: "[MAN]/field reports: accepted only while the RC transmitter is off or not in control"
      verified: true
    light_command:      # [HDR] LightCommandFrame
      layout: "b0 enable (0/1) | b1 front mode | b2 front custom | b3 rear mode | b4 rear custom | b5-6 reserved | b7 count"
      notes: "modes [TYP]: 0 const off, 1 const on, 2 breath, 3 custom (custom = brightness 0..100, unverified range)"
      verified: true
    system_state:       # [HDR] SystemStateFrame, [PAR]
      layout: "b0 vehicle state (0 normal, 1 e-stop, 2 exception) | b1 control mode | b2-3 uint16 battery 0.1 V | b4-5 uint16 error code | b6 reserved | b7 count"
      notes: "error-code bit meanings are firmware specific (manual table) and are only logged, not interpreted"
      verified: true
    motion_state:       # [HDR] MotionStateFrame, [PAR]
      layout: "b0-1 int16 linear mm/s | b2-3 int16 angular 0.001 rad/s | b4-5 int16 lateral | b6-7 int16 steering"
      verified: true
    odometry:           # [HDR] OdometryFrame, [PAR]
      layout: "b0-3 int32 left wheel odometer | b4-7 int32 right wheel odometer"
      unit_m: 0.001
      notes: "layout verified; the unit (mm, cumulative since power-on) is from the manual's v2 table as recalled and NOT verified: ugv_sdk passes the raw integer through. Check with a 1 m tape drive (docs/hardware.md)."
      verified: false
    bms_basic:          # [HDR] BmsBasicFrame, [PAR] DecodeCanFrameV2
      layout: "b0 uint8 SOC % | b1 uint8 SOH % | b2-3 int16 voltage 0.1 V | b4-5 int16 current 0.1 A | b6-7 int16 temperature 0.1 degC"
      notes: "layout and scales as the SDK decodes them; the sign of a charging current is not in the SDK (charging.charging_current_sign), and a field report says some SCOUT Mini units send no valid BMS data: check on the dock (docs/hardware.md, 'Charging contact')"
      verified: false
    error_clear:        # [HDR] StateResetConfigFrame
      layout: "b0 uint8 error clear code (0x00 clear all, per manual; unverified) | b1-7 reserved 0"
      verified: false
limits:
  max_linear_speed_mps: 3.0       # Weston Robot / AgileX specification
  max_angular_speed_radps: 2.5    # unverified (see params.yaml)
  watchdog_s: 0.5                 # motion command receive timeout: the base stops if 0x111 is silent for 500 ms
feedback:
  period_s: 0.02                  # 0x211/0x221 at 50 Hz [MAN]; 0x311 rate not documented (assumed 50 Hz, unverified)
  bms_basic_period_s: 0.1         # 0x361 rate not documented (assumed 10 Hz, unverified)
# Where the base node reads the dock's charging contact (bridge/hardware/charging.py): docking on the
# robot ends `docked` only on it. source: bms_current (0x361's current), can_input (an owner's contact
# frame on the bus: input_id, input_byte, input_mask), none. The launch file's base `charging:`
# parameter overrides any key here.
charging:
  source: bms_current
  charging_current_sign: 1        # UNVERIFIED: +1 = the BMS reports a charging current as positive
  min_current_a: 0.5              # below this, a trickle or noise, not a dock that conducts
  timeout_s: 1.0                  # no BMS frame for this long: contact unknown, nothing published
