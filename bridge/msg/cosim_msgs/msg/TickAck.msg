# A participant has handled tick `tick`; counts = messages it published while doing so
# (they are tagged tick + 1, i.e. visible to everyone at the next tick).
string node
uint64 tick
string[] keys
uint32[] counts
float64 step_wall_s
