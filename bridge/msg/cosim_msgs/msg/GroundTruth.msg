# Privileged ground truth for scoring only (sim/ground_truth).
std_msgs/Header header
uint32 episode
float64 robot_x
float64 robot_y
float64 robot_yaw
float64 dock_x
float64 dock_y
float64 dock_yaw
bool contact
bool docked
float64 position_error_m
float64 heading_error_deg
string[] collisions
