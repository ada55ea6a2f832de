# Everything a sensor process needs to reproduce the world's current look and motion.
# imu_samples: n x 7 row-major (t, gyro xyz [rad/s], accel xyz [m/s^2]) ideal samples at the imu site.
std_msgs/Header header
uint64 tick
uint32 episode
float64[] qpos
float64[] mocap_pos
float64[] mocap_quat
float32[] light
float64[] imu_samples
