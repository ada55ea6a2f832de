# Request to the docking stack: command is "start", "undock" (back out of the dock) or "cancel".
std_msgs/Header header
string command
uint32 request_id
