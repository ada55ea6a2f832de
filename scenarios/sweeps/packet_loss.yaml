# Commands on scout/cmd_vel dropped (the CI scenario: 20 % passes, 97 % fails).
name: packet_loss
description: Packet loss on scout/cmd_vel
base: base/short_start_cmd_link.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.link.drop
    values: [0.0, 0.2, 0.5, 0.8, 0.9, 0.97]
