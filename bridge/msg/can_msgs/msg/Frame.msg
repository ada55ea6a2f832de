# One raw CAN frame, as ros2_socketcan carries it on its from_can_bus / to_can_bus topics
# (the can_msgs/Frame of ros_canopen). `data` holds the frame's bytes exactly; only the first
# `dlc` are meaningful.
std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
