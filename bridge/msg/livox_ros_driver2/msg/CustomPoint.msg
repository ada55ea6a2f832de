# livox_ros_driver2/msg/CustomPoint: one point of a CustomMsg (xfer_format 1)
uint32 offset_time
float32 x
float32 y
float32 z
uint8 reflectivity
uint8 tag
uint8 line
