# A constant z-gyro bias of the MID-360's IMU (the CI scenario: 1 deg/s passes, 15 deg/s fails).
name: gyro_bias
description: IMU gyro z bias
base: base/short_start.yaml
policies: [expert, marker, dvdp]
episodes: 4
parameters:
  - field: faults.imu.gyro_bias_dps[2]
    values: [0.0, 1.0, 3.0, 6.0, 10.0, 15.0]
