"""A dataset sample's start frame, rendered again from its recipe.

The generator keeps, in each sample's ``meta.render``, what the simulated D455 rendered the start
frame from: the episode's ``sim/episode`` begin description (scene, scene seed, randomisation) and
the ``sim/state`` of the frame's stamp (every qpos, the mocap poses, the look values: lights and
fault geometry), with the camera's own settings in ``meta.d455`` (size, render quality, the
imperfections). :func:`render_start_frame` feeds exactly those two messages to a
:class:`~cosim.sim.sensor_nodes.CameraNode`, the node that rendered the frame during generation,
so the same code on the same renderer gives the same bytes; the camera's noise generator is seeded
from the episode seed as in the run, and the start frame is the first frame that generator draws
for.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from bridge import messages as msgs


class RecipeError(ValueError):
    """A sample's render recipe is missing or malformed (names the sample and the field)."""


class _OneTickIO:
    """The two inputs of one camera step, and what the node publishes in it."""

    def __init__(self, inputs: dict[str, list[Any]]):
        self._inputs = inputs
        self.published: dict[str, Any] = {}

    def take(self, name: str) -> list[Any]:
        return self._inputs.pop(name, [])

    def publish(self, name: str, msg: Any) -> None:
        self.published[name] = msg


def _messages(render: dict[str, Any], where: str) -> tuple[Any, Any, float]:
    try:
        episode, state = render["episode"], render["state"]
        stamp = float(state["stamp_s"])
        begin = msgs.make(
            msgs.EPISODE_CONTROL,
            header=float(episode.get("t0", 0.0)),
            command="begin",
            episode=int(state["episode"]),
            seed=int(episode["seed"]),
            config_json=json.dumps(episode),
        )
        sim_state = msgs.make(
            msgs.SIM_STATE,
            header=msgs.header(stamp, "world"),
            tick=int(state["tick"]),
            episode=int(state["episode"]),
            imu_samples=np.zeros(0),
            qpos=np.asarray(state["qpos"], dtype=np.float64),
            mocap_pos=np.asarray(state["mocap_pos"], dtype=np.float64),
            mocap_quat=np.asarray(state["mocap_quat"], dtype=np.float64),
            look_keys=[str(k) for k in state["look_keys"]],
            look_sizes=np.asarray(state["look_sizes"], dtype=np.uint32),
            look_values=np.asarray(state["look_values"], dtype=np.float64),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise RecipeError(f"{where}: meta.render is malformed ({type(err).__name__}: {err})") from None
    return begin, sim_state, stamp


def render_start_frame(meta: dict[str, Any], where: str = "sample") -> dict[str, Any]:
    """``{'rgb': (H,W,3) uint8, 'depth': (H,W) uint16 mm, 'K': (3,3), 'D': (5,)}`` of the start
    frame of the sample whose ``meta`` this is (``meta.render`` and ``meta.d455``)."""
    from cosim.sim.sensor_nodes import CameraNode

    render, d455 = meta.get("render"), meta.get("d455")
    if not isinstance(render, dict) or not isinstance(d455, dict):
        raise RecipeError(f"{where}: no render recipe (meta.render and meta.d455 are needed)")
    begin, state, stamp = _messages(render, where)
    # The run's camera opened its first-frame gate at its first step (t ~ 0) and rendered on the
    # recipe's stamp; here that stamp is the first step, so the gate opens at once. Nothing else
    # of the frame depends on the gate (it draws no noise).
    node = CameraNode(d455={**d455, "first_frame_after_s": 0.0})
    try:
        io = _OneTickIO({"/sim/episode": [begin], "/sim/state": [state]})
        node.step(io)
    finally:
        node.stop(io)
    color = io.published.get("camera/color/image_raw")
    depth = io.published.get("camera/aligned_depth_to_color/image_raw")
    info = io.published.get("camera/color/camera_info")
    if color is None or depth is None or info is None:
        raise RecipeError(
            f"{where}: the camera rendered no frame at t = {stamp} s (meta.d455's rates and "
            "first_frame_after_s must put a frame on the recipe's stamp)"
        )
    return {
        "rgb": np.array(msgs.image_to_array(color), dtype=np.uint8),
        "depth": np.array(msgs.image_to_array(depth), dtype=np.uint16),
        "K": np.asarray(info.k, dtype=np.float64).reshape(3, 3),
        "D": np.resize(np.asarray(info.d, dtype=np.float64), 5) if len(info.d) else np.zeros(5),
    }
