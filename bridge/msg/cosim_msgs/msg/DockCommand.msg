# Request to the docking stack: command is "start" or "cancel".
std_msgs/Header header
string command
uint32 request_id
