# Lockstep tick k from the co-simulation master (the world).
# counts[i] = number of messages tagged with this tick published on keys[i];
# a participant handles the tick only once it holds all of them.
uint64 tick
builtin_interfaces/Time stamp
float64 dt
string[] keys
uint32[] counts
