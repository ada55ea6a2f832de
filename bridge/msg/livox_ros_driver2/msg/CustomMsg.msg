# livox_ros_driver2/msg/CustomMsg: a MID-360 scan with per-point times (xfer_format 1).
# offset_time of each point: nanoseconds after timebase (the scan's first point).
std_msgs/Header header
uint64 timebase
uint32 point_num
uint8 lidar_id
uint8[3] rsvd
livox_ros_driver2/CustomPoint[] points
