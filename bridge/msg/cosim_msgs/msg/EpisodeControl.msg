# Runner -> world: reset to a new episode or stop. config_json is the episode
# description (scene, seed, start pose, faults) as JSON text, never pickle.
std_msgs/Header header
string command
uint32 episode
uint64 seed
string config_json
