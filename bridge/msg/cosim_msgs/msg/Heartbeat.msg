# Application heartbeat, sent from a thread of every process; a hung (SIGSTOPped)
# process stops sending it.
string node
uint32 pid
uint64 seq
float64 wall_time
