"""The process runtime the simulation and the robot share: lockstep master, launcher, recorder,
replay and the `cosim robot` commands. Imports `bridge` and `robots` only (docs/architecture.md)."""
