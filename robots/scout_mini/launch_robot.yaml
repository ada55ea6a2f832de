# Real-robot launch description for runtime.launcher (realtime mode): the SCOUT Mini's CAN base
# adapter plus the unchanged policy and controller processes. See docs/hardware.md.
#
# The sensors are NOT started here: they come from ROS 2 drivers on the robot computer, bridged
# onto Zenoh by zenoh-bridge-ros2dds (ROS topic /scout/X <-> Zenoh key scout/X):
#   realsense-ros (D455)     camera_namespace:=scout camera_name:=camera align_depth.enable:=true
#       -> scout/camera/color/image_raw (rgb8), scout/camera/color/camera_info,
#          scout/camera/aligned_depth_to_color/image_raw (16UC1, mm)
#   livox_ros_driver2 (MID-360, robots/scout_mini/launch/mid360_scout.launch.py: namespace /scout)
#       -> scout/livox/lidar (PointCloud2), scout/livox/imu (Imu)
# Published here: scout/odom + scout/base/state (base), scout/cmd_vel, scout/odometry/filtered,
# scout/dock/status (controller), scout/dock/plan, scout/dock/policy_event (policy).
# The operator sends scout/dock/start (cosim_msgs/DockCommand) to begin docking (`cosim robot dock`)
# and may latch the software e-stop with scout/estop (std_msgs/Bool true; false releases).
#
# Extrinsics are NOT repeated here: the policy's camera extrinsic and the controller's LiDAR mount
# come from robots/scout_mini/params.yaml (sensors.d455_*, sensors.mid360_*), the same entries the
# simulated sensors are mounted with. Measure them on your robot and edit params.yaml.
#
# Driver variants: `remap` renames a node's topics (ROS remapping; a leading / is absolute):
#   realsense-ros started without camera_namespace (topics /camera/camera/...): on the policy
#     remap: {camera/color/image_raw: /camera/camera/color/image_raw,
#             camera/color/camera_info: /camera/camera/color/camera_info,
#             camera/aligned_depth_to_color/image_raw: /camera/camera/aligned_depth_to_color/image_raw}
#   scout_ros2 (AgileX's driver) as the base instead of ours, listening on absolute /cmd_vel and
#     publishing /odom: drop the `base` node and on the controller
#     remap: {cmd_vel: /cmd_vel, odom: /odom}
#
# Run it with `cosim robot up` (realtime mode, robot time): there is no world, no sim/clock, no
# lockstep tick on the robot.
nodes:
  - name: base
    node: bridge.hardware.scout_can:ScoutBaseNode
    params:
      interface: socketcan
      channel: can0
      bitrate: 500000
      # Speed caps: tighter than the hardware limits (3.0 m/s, 2.5 rad/s) but above the DWA's
      # 0.35 m/s and 1.0 rad/s, so the controller is never clamped while a runaway is bounded.
      max_linear_mps: 0.5
      max_angular_radps: 1.2
      cmd_timeout_s: 0.25        # stale cmd_vel -> zero for zero_hold_s, then silence
      zero_hold_s: 0.2
      feedback_timeout_s: 0.25   # no CAN feedback -> zero
      estop_release_hold_s: 1.0  # zero for 1 s after an e-stop (the base's or scout/estop) clears
      # The dock's charging contact (docked needs it): hardware.yaml's `charging` section, any key
      # here overriding it, e.g. an owner's contact switch on the bus instead of the BMS current:
      #   charging: {source: can_input, input_id: 0x5A0, input_byte: 0, input_mask: 0x01}
    restart: on_failure          # a CAN error that kills the process: the base watchdog stops the
    max_restarts: 3              # robot within 0.5 s, the restart re-enables CAN control
  - name: controller
    node: policies.nodes:ControllerNode
    params:
      use_ekf: true
      # livox_ros_driver2 xfer_format 0 (PointCloud2); with xfer_format 1 (CustomMsg, per-point
      # times) set livox_custom: the scan is read as such and deskewed with the EKF's twist.
      lidar_format: pointcloud2
      # The policy says "alive" every 0.1 s while docking; silent for 0.4 s (dead or hung) ->
      # zero velocity and the typed failure policy_lost, never an approach on a stale plan.
      policy_timeout_s: 0.4
      docking:
        # Docked only on the charger's contact signal (battery_state CHARGING): reaching the
        # docked pose without it fails as no_contact.
        require_contact: true
        # As in simulation for every perception policy (cosim.run.graph.PERCEPTION_DOCKING): seat
        # the contacts across the charging band, back off 1 m (into the range where the camera
        # policy works) before a re-plan, ignore the dock as an obstacle in a box that allows for
        # a perceived dock pose some centimetres off. Not the acquire turn: on the robot the operator starts
        # docking with the dock in view, and the robot does not turn on its own to search for it.
        seat: true
        backoff_distance_m: 1.0
        dock_region_near_m: 0.25
        dock_region_side_m: 0.1
    restart: never               # the docking state would be lost; a dead controller = cmd_vel stale = stop
  - name: policy
    node: policies.nodes:PolicyNode
    params:
      # DVDP with the shipped checkpoint (models/dvdp_compact.safetensors); another checkpoint:
      #   policy_args: {ckpt: /path/on/robot/dvdp.safetensors}   (or `cosim robot up --ckpt PATH`)
      # (its step must stay under policy_timeout_s: dvdp_compact, ~30 ms a plan, does). The AprilTag
      # baseline needs no checkpoint: policy: marker (or `cosim robot up --policy marker`).
      policy: dvdp
      heartbeat_period_s: 0.1
    restart: never
