"""Running scenarios: `cosim run` (command.py), the process graph (graph.py), reports, progress,
parallel episodes, `cosim compare` and `cosim sweep`."""
