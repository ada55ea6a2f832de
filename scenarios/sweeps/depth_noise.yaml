# D455 stereo depth noise scaled up.
name: depth_noise
description: Depth noise factor of the D455
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.depth.noise_scale
    values: [1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
