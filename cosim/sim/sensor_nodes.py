"""Sensor processes: the simulated D455 and MID-360 (+ its IMU) as nodes.

Each sensor process rebuilds the episode's scene from the ``sim/episode`` description
(scene builds are deterministic), applies the world's ``sim/state`` every tick and
renders / casts from its own copy. It publishes exactly the topics and types of the real
drivers (realsense-ros, livox_ros_driver2), so a real sensor can replace the process.
"""

from __future__ import annotations

import json
import logging
from typing import Any, ClassVar

import numpy as np

from bridge import messages as msgs
from bridge.node import Input, Node, NodeIO, Output
from cosim.sim.world_process import build_world, full_render_state, unpack_render_state

log = logging.getLogger(__name__)

COLOR_FRAME = "camera_color_optical_frame"
LIVOX_FRAME = "livox_frame"


class _SceneFollower(Node):
    """Keeps a local copy of the world's scene and state in step with the world process."""

    inputs: ClassVar[list[Input]] = [
        Input("/sim/episode", msgs.EPISODE_CONTROL),
        Input("/sim/state", msgs.SIM_STATE),
    ]

    def __init__(self, scenario: str | None = None):
        self.scenario_path = scenario
        self.world = None
        self.episode: dict[str, Any] | None = None
        self._template = None
        self.faults = None
        self._fault_list = ()
        if scenario:
            from cosim.scenario import load_scenario

            self._fault_list = load_scenario(scenario).faults

    def make_sensor(self, world, seed: int) -> None:
        raise NotImplementedError

    def follow(self, io: NodeIO) -> Any | None:
        """Apply the newest episode/state; return the newest SimState or None."""
        for ep in io.take("/sim/episode"):
            if ep.command != "begin":
                continue
            desc = json.loads(ep.config_json)
            self.episode = desc
            self.world = build_world(desc["scene"], int(desc["seed"]), desc["randomize"])
            self._template = full_render_state(self.world)
            self.make_sensor(self.world, int(desc["seed"]))
        states = io.take("/sim/state")
        if self.world is None or not states:
            return None
        state = states[-1]
        from cosim.faults import apply_render_state_extra

        look = unpack_render_state(state, self._template)
        self.world.apply_render_state(self.world.model, self.world.data, look)
        apply_render_state_extra(self.world.model, self.world.data, look)
        return states


class CameraNode(_SceneFollower):
    """RealSense D455: colour rgb8 + aligned depth 16UC1 (mm), each with camera_info."""

    name = "camera"
    period_s = 0.0
    outputs: ClassVar[list[Output]] = [
        Output("camera/color/image_raw", msgs.IMAGE, qos="sensor"),
        Output("camera/color/camera_info", msgs.CAMERA_INFO, qos="sensor"),
        Output("camera/aligned_depth_to_color/image_raw", msgs.IMAGE, qos="sensor"),
        Output("camera/aligned_depth_to_color/camera_info", msgs.CAMERA_INFO, qos="sensor"),
    ]

    def __init__(self, scenario: str | None = None, d455: dict[str, Any] | None = None):
        super().__init__(scenario)
        from cosim.sim.sensors.d455 import D455Config

        self.config = D455Config.from_dict(d455 or {}, "camera.d455")
        self.camera = None

    def make_sensor(self, world, seed: int) -> None:
        from cosim.sim.sensors.d455 import D455

        if self.camera is not None:
            self.camera.close()
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA3]))
        self.camera = D455(world.model, world.data, self.config, rng)
        if self._fault_list:
            from cosim.faults import SensorFaults

            self.faults = SensorFaults(
                self._fault_list,
                self.camera,
                None,
                None,
                np.random.default_rng(np.random.SeedSequence([seed, 0xCA4])),
            )

    def step(self, io: NodeIO) -> None:
        states = self.follow(io)
        if states is None or self.camera is None:
            return
        now = msgs.stamp_s(states[-1].header)
        if self.faults is not None:
            self.faults.apply(now - float(self.episode["t0"]))
        frames = self.camera.step(now)
        if not frames:
            return
        ci = self.camera.camera_info()
        info = msgs.camera_info(now, COLOR_FRAME, ci["width"], ci["height"], ci["K"], ci["D"])
        if "color" in frames:
            io.publish(
                "camera/color/image_raw", msgs.image_from_array(frames["color"], now, COLOR_FRAME, "rgb8")
            )
            io.publish("camera/color/camera_info", info)
        if "depth" in frames:
            io.publish(
                "camera/aligned_depth_to_color/image_raw",
                msgs.image_from_array(frames["depth"], now, COLOR_FRAME, "16UC1"),
            )
            io.publish("camera/aligned_depth_to_color/camera_info", info)

    def stop(self, io: NodeIO) -> None:
        if self.camera is not None:
            self.camera.close()


class LidarNode(_SceneFollower):
    """Livox MID-360: PointCloud2 (x, y, z, intensity) at 10 Hz and the built-in IMU at 200 Hz."""

    name = "lidar"
    period_s = 0.0
    outputs: ClassVar[list[Output]] = [
        Output("livox/lidar", msgs.POINTCLOUD2, qos="sensor"),
        Output("livox/imu", msgs.IMU, qos="sensor"),
    ]

    def __init__(
        self,
        scenario: str | None = None,
        mid360: dict[str, Any] | None = None,
        imu: dict[str, Any] | None = None,
    ):
        super().__init__(scenario)
        from cosim.sim.sensors.imu import ImuConfig
        from cosim.sim.sensors.lidar import Mid360Config

        self.lidar_config = Mid360Config.from_dict(mid360 or {}, "lidar.mid360")
        self.imu_config = ImuConfig.from_dict(imu or {}, "lidar.imu")
        self.lidar = None
        self.imu = None
        self._next_imu_t: float | None = None

    def make_sensor(self, world, seed: int) -> None:
        from cosim.sim.sensors.imu import ImuModel
        from cosim.sim.sensors.lidar import Mid360

        self.lidar = Mid360(
            world.model,
            world.data,
            self.lidar_config,
            np.random.default_rng(np.random.SeedSequence([seed, 0x11D])),
        )
        self.imu = ImuModel(self.imu_config, np.random.default_rng(np.random.SeedSequence([seed, 0x1A0])))
        self._t0 = float(self.episode["t0"])
        if self._fault_list:
            from cosim.faults import SensorFaults

            self.faults = SensorFaults(
                self._fault_list,
                None,
                self.lidar,
                self.imu,
                np.random.default_rng(np.random.SeedSequence([seed, 0x11E])),
            )

    def step(self, io: NodeIO) -> None:
        states = self.follow(io)
        if states is None or self.lidar is None:
            return
        now = msgs.stamp_s(states[-1].header)
        if self.faults is not None:
            self.faults.apply(now - self._t0)
        period = 1.0 / self.imu_config.rate_hz
        for st in states:
            samples = np.asarray(st.imu_samples).reshape(-1, 7)
            for t, gx, gy, gz, ax, ay, az in samples:
                if self._next_imu_t is None:
                    self._next_imu_t = t
                if t + 1e-9 < self._next_imu_t:
                    continue
                self._next_imu_t += period * max(1, int((t - self._next_imu_t) / period + 1e-9) + 1)
                g, a = self.imu.sample(np.array([gx, gy, gz]), np.array([ax, ay, az]), period)
                io.publish("livox/imu", msgs.imu(float(t), g, a, LIVOX_FRAME))
        # Episode-relative lidar time keeps the scan pattern phase identical per episode.
        cloud = self.lidar.step(now - self._t0)
        if cloud is not None and self.faults is not None and self.faults.drop_lidar_frame():
            cloud = None
        if cloud is not None:
            io.publish("livox/lidar", msgs.pointcloud_from_array(cloud, now, LIVOX_FRAME))
