# nav2_msgs/action/UndockRobot result: error_code 0 NONE, 902 DOCK_NOT_VALID, 905 FAILED_TO_CONTROL, 999 UNKNOWN
bool success
uint16 error_code
