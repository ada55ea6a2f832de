# nav2_msgs/action/DockRobot feedback: state 0 NONE, 1 NAV_TO_STAGING_POSE, 2 INITIAL_PERCEPTION,
# 3 CONTROLLING, 4 WAIT_FOR_CHARGE, 5 RETRY
uint16 state
builtin_interfaces/Duration docking_time
uint16 num_retries
