"""The dataset's privileged expert controller: ground-truth pose and the scene's obstacle geometry.

The expert that collects the docking dataset is a data collector, not the system under test, so
during ``cosim dataset generate`` it may read what only the simulator knows (the ``privileged``
expert, :data:`cosim.dataset.generate.EXPERTS`):

- the robot's pose and velocity from MuJoCo's state instead of wheel odometry + IMU through the
  EKF (no IMU stream, no fusion);
- obstacle points for the DWA from the scene's footprints (clutter, the dock housing) and room
  walls, sampled along their outlines at the DWA's voxel size, instead of a simulated MID-360
  cloud (no ray casting, no point-cloud messages).

Everything else is the controller the robot runs (:class:`policies.nodes.ControllerNode`): the
docking state machine, the DWA and its parameters, the plan handling. Physics stays MuJoCo with
wheel slip, so the label is still the path the robot actually drove. It exists in-process only
(it holds a reference to the world node's :class:`cosim.sim.world.World`); ``docs/dataset_format.md``
says what this changes in the labels and what it saves.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from bridge.node import Input, NodeIO
from cosim.sim.world_process import TICK_DT_S, WorldNode
from policies.nodes import ControllerNode

#: Spacing of the outline points: the DWA keeps one point per 2 cm voxel near the robot anyway.
OUTLINE_STEP_M = 0.02
#: Obstacles lower than this are under the LiDAR's obstacle band (5-60 cm above the floor).
MIN_OBSTACLE_HEIGHT_M = 0.05
#: The obstacle points are refreshed at the MID-360's frame rate: a LiDAR frame, taken in
#: ``base_link`` at scan time, likewise serves the 2-3 control cycles until the next one (and the
#: DWA's per-frame cache hits for them).
REFRESH_PERIOD_S = 0.1
#: Outline points farther than this from the robot are dropped before the DWA sees them; the DWA
#: itself crops at its reach (horizon, probe, footprint and soft clearance: about 2.7 m).
CROP_RADIUS_M = 4.0


def _outline(corners: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` metres along the closed polygon ``corners`` (K, 2), corners included."""
    out = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        n = max(1, int(math.ceil(float(np.hypot(*(b - a))) / step)))
        t = np.arange(n)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out)


def obstacle_outline_points(build: Any, step: float = OUTLINE_STEP_M) -> np.ndarray:
    """World-frame (N, 2) points on the outlines of the scene's obstacles and on the room walls.

    What a 360-degree LiDAR's obstacle band could return in this scene, without occlusion: every
    face, also those it would not see; the DWA only gets more careful for it.
    """
    parts = [
        _outline(fp.corners(), step)
        for fp in getattr(build, "obstacles", [])
        if getattr(fp, "height", 1.0) >= MIN_OBSTACLE_HEIGHT_M
    ]
    xmin, ymin, xmax, ymax = build.room
    parts.append(_outline(np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]]), step))
    return np.concatenate(parts).astype(np.float64)


def to_base_frame(points_world: np.ndarray, pose: tuple[float, float, float], radius: float) -> np.ndarray:
    """World points -> ``base_link`` of a robot at ``pose`` (x, y, yaw), those within ``radius``."""
    d = points_world - np.array(pose[:2])
    near = np.einsum("ij,ij->i", d, d) <= radius * radius
    d = d[near]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


_SENSOR_TOPICS = ("odom", "livox/imu", "livox/lidar")


class PrivilegedControllerNode(ControllerNode):
    """:class:`ControllerNode` fed by the simulator's truth: pose, velocity and obstacle outlines.

    ``world_node`` is the run's :class:`WorldNode` (same process). The pose is the state after the
    world's tick, the one the odometry message of that tick describes; it is stamped as that
    message would be (``now + TICK_DT_S``), so plans are placed where the robot stood when the
    oracle pose they were planned from was taken. It subscribes to none of the sensor topics.
    """

    inputs: ClassVar[list[Input]] = [i for i in ControllerNode.inputs if i.name not in _SENSOR_TOPICS]

    def __init__(self, world_node: WorldNode, **kwargs: Any):
        super().__init__(**kwargs)
        self.world_node = world_node
        self._outline_for: Any = None  # the World whose outline points are cached
        self._outline: np.ndarray = np.zeros((0, 2))
        self._pose: tuple[float, float, float] | None = None  # this step's true pose
        self._points: np.ndarray | None = None  # the current "frame" of obstacle points
        self._points_t = -math.inf

    def _estimate(self, io: NodeIO) -> tuple[tuple[float, float, float] | None, tuple[float, float] | None]:
        world = self.world_node.world
        self._pose = None
        if world is None:
            return None, None
        gt = world.ground_truth()
        pose = self._pose = (gt.x, gt.y, gt.yaw)
        self.history.append((round(io.now + TICK_DT_S, 9), pose))
        return pose, (gt.v, gt.w)

    def _obstacles(self, io: NodeIO) -> np.ndarray | None:
        world = self.world_node.world
        if world is None or self._pose is None:  # _estimate runs first in every step
            return None
        if world is not self._outline_for:  # a new episode's scene
            self._outline_for, self._outline = world, obstacle_outline_points(world.build)
            self._points_t = -math.inf
        if io.now - self._points_t >= REFRESH_PERIOD_S - 1e-9:
            self._points = to_base_frame(self._outline, self._pose, CROP_RADIUS_M)
            self._points.flags.writeable = False  # shared by the cycles of this frame
            self._points_t = io.now
        return self._points
