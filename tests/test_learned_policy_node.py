"""The dvdp policy node: a checkpoint from `cosim train` turns one RGB-D frame into a docking plan."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bridge import messages as msgs
from bridge.node import Input, Node, NodeRuntime, Output
from bridge.transport import LocalBus
from policies.nodes import PolicyNode


class _Feeder(Node):
    name = "feeder"
    outputs = [
        Output("camera/color/image_raw", msgs.IMAGE),
        Output("camera/color/camera_info", msgs.CAMERA_INFO),
        Output("camera/aligned_depth_to_color/image_raw", msgs.IMAGE),
        Output("dock/start", msgs.DOCK_COMMAND),
    ]
    inputs = [Input("dock/plan", msgs.PATH)]

    def __init__(self, rgb, depth, K):
        self.rgb, self.depth, self.K = rgb, depth, K
        self.plans = []

    def step(self, io):
        self.plans += io.take("dock/plan")
        io.publish("camera/color/image_raw", msgs.image_from_array(self.rgb, io.now, "cam"))
        io.publish("camera/color/camera_info", msgs.camera_info(io.now, "cam", 64, 48, self.K))
        io.publish(
            "camera/aligned_depth_to_color/image_raw", msgs.image_from_array(self.depth, io.now, "cam")
        )
        if io.tick == 1:
            io.publish(
                "dock/start", msgs.make(msgs.DOCK_COMMAND, header=io.now, command="start", request_id=1)
            )


def test_checkpoint_becomes_a_plan_on_the_bus(tmp_path):
    from policies.dvdp import build_model, get_config
    from policies.train import save_checkpoint

    torch.manual_seed(0)
    cfg = get_config("dvdp_compact")
    model = build_model(cfg).eval()
    ckpt = save_checkpoint(tmp_path / "model.safetensors", model, cfg)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth = rng.integers(500, 3000, (48, 64), dtype=np.uint16)
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])
    bus = LocalBus()
    feeder = _Feeder(rgb, depth, K)
    pol = PolicyNode(policy="dvdp", policy_args={"ckpt": str(ckpt)})
    rts = [NodeRuntime(feeder, bus.transport()), NodeRuntime(pol, bus.transport())]
    for k in range(8):
        for rt in rts:
            rt.handle_tick(k, k * 0.04, {}, k + 1)
    assert len(feeder.plans) == 1  # planned once per start request
    xy, yaw = msgs.path_to_arrays(feeder.plans[0])
    assert xy.shape == (cfg.num_points + 1, 2) and np.all(np.isfinite(xy))
    assert xy[0].tolist() == [0.0, 0.0]  # the plan starts at the robot, in base_link
    # The node's plan is exactly the network's prediction for that frame.
    batch = {
        "rgb": torch.from_numpy(rgb)[None],
        "depth": torch.from_numpy(depth.astype(np.float32))[None],
        "depth_scale": torch.tensor([1000.0]),
        "K": torch.from_numpy(K.astype(np.float32))[None],
        "T_base_camera": torch.from_numpy(pol.T_base_camera.astype(np.float32))[None],
    }
    with torch.no_grad():
        out = model.predict(batch)
    np.testing.assert_allclose(xy[1:], out["xy"][0].numpy(), atol=1e-5)
    cs = out["cs"][0].numpy()
    np.testing.assert_allclose(yaw[1:], np.arctan2(cs[:, 1], cs[:, 0]), atol=1e-5)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope"):
        PolicyNode(policy="dvdp", policy_args={"ckpt": str(tmp_path / "nope.safetensors")})
    with pytest.raises(ValueError, match="ckpt"):
        PolicyNode(policy="dvdp")
