# nav2_msgs/action/DockRobot goal (Nav2 docking server): which dock, or where it is.
bool use_dock_id
string dock_id
geometry_msgs/PoseStamped dock_pose
string dock_type
float32 max_staging_time
bool navigate_to_staging_pose
