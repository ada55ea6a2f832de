# Every light's intensity scaled down (harder as it falls: the values decrease).
name: light_level
description: Scene light level, from full to nearly dark
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.lighting.intensity
    values: [1.0, 0.5, 0.25, 0.1, 0.05, 0.02]
