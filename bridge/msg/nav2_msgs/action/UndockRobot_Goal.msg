# nav2_msgs/action/UndockRobot goal (Nav2 docking server)
string dock_type
float32 max_undocking_time
