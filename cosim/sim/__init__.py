"""The simulated world: scenes, physics and the emulated SCOUT base, the world process, the
simulated D455, MID-360 and IMU and their processes, the virtual CAN base."""
