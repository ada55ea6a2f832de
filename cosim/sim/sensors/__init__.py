"""Simulated sensors as algorithms on a MuJoCo (model, data) pair, without transport.

``D455`` (colour + aligned depth), ``Mid360`` (LiDAR point clouds), ``ImuModel`` (the
MID-360's IMU); imperfections are seeded, composable objects in ``corruptors``.
"""

from cosim.sim.sensors.d455 import D455, D455Config, D455Imperfections, RenderQuality, sample_render_quality
from cosim.sim.sensors.imu import ImuConfig, ImuModel, read_ideal_imu
from cosim.sim.sensors.lidar import Mid360, Mid360Config, Mid360Imperfections, encode_points

__all__ = [
    "D455",
    "D455Config",
    "D455Imperfections",
    "RenderQuality",
    "sample_render_quality",
    "Mid360",
    "Mid360Config",
    "Mid360Imperfections",
    "encode_points",
    "ImuConfig",
    "ImuModel",
    "read_ideal_imu",
]
