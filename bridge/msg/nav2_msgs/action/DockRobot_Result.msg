# nav2_msgs/action/DockRobot result: error_code 0 NONE, 901 DOCK_NOT_IN_DB, 902 DOCK_NOT_VALID,
# 903 FAILED_TO_STAGE, 904 FAILED_TO_DETECT_DOCK, 905 FAILED_TO_CONTROL, 906 FAILED_TO_CHARGE, 999 UNKNOWN
bool success
uint16 error_code
uint16 num_retries
