# Delay on scout/cmd_vel (the CI scenario: 60 ms + 40 ms jitter passes, 400 ms fails).
name: cmd_latency
description: Command latency on scout/cmd_vel
base: base/short_start_cmd_link.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.link.delay_ms
    values: [0.0, 50.0, 100.0, 200.0, 400.0, 800.0]
