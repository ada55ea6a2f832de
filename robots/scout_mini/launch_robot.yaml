# Real-robot launch description for cosim.launcher (realtime mode): the SCOUT Mini's CAN base
# adapter plus the unchanged policy and controller processes. See docs/hardware.md.
#
# The sensors are NOT started here: they come from ROS 2 drivers on the robot computer, bridged
# onto Zenoh by zenoh-bridge-ros2dds (ROS topic /scout/X <-> Zenoh key scout/X):
#   realsense-ros (D455)     camera_namespace:=scout camera_name:=camera align_depth.enable:=true
#       -> scout/camera/color/image_raw (rgb8), scout/camera/color/camera_info,
#          scout/camera/aligned_depth_to_color/image_raw (16UC1, mm)
#   livox_ros_driver2 (MID-360, under ROS namespace /scout)
#       -> scout/livox/lidar (PointCloud2), scout/livox/imu (Imu)
# Published here: scout/odom + scout/base/state (base), scout/cmd_vel, scout/odometry/filtered,
# scout/dock/status (controller), scout/dock/plan, scout/dock/policy_event (policy).
# The operator sends scout/dock/start (cosim_msgs/DockCommand) to begin docking.
#
# Run it with mode="realtime" (docs/hardware.md, "Start"): there is no world, no sim/clock, no
# lockstep tick on the robot.
nodes:
  - name: base
    node: bridge.hardware.scout_can:ScoutBaseNode
    params:
      interface: socketcan
      channel: can0
      bitrate: 500000
      # Tighter than the hardware limits (3.0 m/s, 2.5 rad/s) but above the DWA's 0.35 m/s and
      # 1.0 rad/s, so the controller is never clamped while a runaway is bounded.
      max_linear_mps: 0.5
      max_angular_radps: 1.2
      cmd_timeout_s: 0.25        # stale cmd_vel -> zero for zero_hold_s, then silence
      zero_hold_s: 0.2
      feedback_timeout_s: 0.25   # no CAN feedback -> zero
      estop_release_hold_s: 1.0  # zero for 1 s after an e-stop clears
    restart: on_failure          # a CAN error that kills the process: the base watchdog stops the
    max_restarts: 3              # robot within 0.5 s, the restart re-enables CAN control
  - name: controller
    node: policies.nodes:ControllerNode
    params:
      # Measure on the robot: MID-360 optical centre in base_link (x, y, z), metres.
      lidar_mount_xyz: [0.10, 0.0, 0.31]
      use_ekf: true
    restart: never               # the docking state would be lost; a dead controller = cmd_vel stale = stop
  - name: policy
    node: policies.nodes:PolicyNode
    params:
      # marker (AprilTag on the dock) needs no checkpoint; for the learned policy use
      #   policy: dvdp
      #   policy_args: {ckpt: /path/on/robot/dvdp.safetensors}
      policy: marker
      # Measure on the robot: camera_color_optical_frame -> base_link, 4 x 4 (this is the CAD mount).
      T_base_camera:
        - [0.0, 0.0, 1.0, 0.31]
        - [-1.0, 0.0, 0.0, 0.0]
        - [0.0, -1.0, 0.0, 0.22]
        - [0.0, 0.0, 0.0, 1.0]
    restart: never
