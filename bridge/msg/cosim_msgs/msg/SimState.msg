# Everything a sensor process needs to reproduce the world's current look and motion.
# imu_samples: n x 7 row-major (t, gyro xyz [rad/s], accel xyz [m/s^2]) ideal samples at the imu site.
std_msgs/Header header
uint64 tick
uint32 episode
float64[] qpos
float64[] mocap_pos
float64[] mocap_quat
# Everything else that changes the look (lights, headlight, fault bodies' shapes), as named
# flat arrays: look_values holds the arrays of look_keys back to back, look_sizes their lengths.
string[] look_keys
uint32[] look_sizes
float64[] look_values
float64[] imu_samples
