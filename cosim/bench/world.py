"""Benchmark of the world's physics core: ``World.step`` against a bare ``mj_step`` loop.

Both loops run the same compiled model from the same state for the same number of physics steps,
in the same process, so the ratio isolates the Python-side cost of the base emulation (firmware
ramps, watchdog, encoder odometry, IMU capture, contact scan).
"""

from __future__ import annotations

import math
import time
from typing import Any

import mujoco

from cosim.bench.figures import figure
from cosim.sim.scenes import build_scene
from cosim.sim.world import World

CONTROL_PERIOD = 0.02  # 50 Hz cmd_vel, as the controller node sends


def _bench_scene(scene: str, seconds: float, seed: int = 0) -> dict[str, float]:
    build = build_scene(scene, seed, {"textures": True, "lighting": True, "clutter": 4})
    world = World(build)
    world.reset()
    n_ctrl = max(1, int(round(seconds / CONTROL_PERIOD)))
    # A gentle arc keeps the robot moving (contacts, odometry) without hitting anything in 'seconds'.
    t0 = time.perf_counter()
    steps = 0
    for k in range(n_ctrl):
        world.set_cmd(0.3, 0.4 * math.sin(k * CONTROL_PERIOD))
        steps += world.step(CONTROL_PERIOD)
    world_wall = time.perf_counter() - t0
    sim_s = world.time

    model = build.model
    data = mujoco.MjData(model)
    world.reset()
    data.qpos[:] = world.data.qpos
    mujoco.mj_forward(model, data)
    data.ctrl[:] = 2.0
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    bare_wall = time.perf_counter() - t0
    return {
        "physics_steps": steps,
        "sim_seconds": sim_s,
        "world_steps_per_s": steps / world_wall,
        "bare_mj_step_per_s": steps / bare_wall,
        "overhead_ratio": world_wall / bare_wall,  # > 1: World.step is this many times slower
        "world_realtime_factor": sim_s / world_wall,
        "bare_realtime_factor": sim_s / bare_wall,
    }


def bench_world(scenes: list[str], seconds: float) -> dict:
    """Physics steps/s of ``World.step`` vs bare ``mj_step`` per scene, and the realtime factor."""
    if seconds <= 0:
        raise ValueError(f"bench_world: seconds must be > 0, got {seconds}")
    results = {s: _bench_scene(s, seconds) for s in scenes}
    return {"what": "world", "timestep_s": 0.002, "control_period_s": CONTROL_PERIOD, "scenes": results}


def section(quick: bool = False) -> dict[str, Any]:
    from cosim.sim.scenes import SCENES

    scenes = ["living_room"] if quick else list(SCENES)
    res = bench_world(scenes, 2.0 if quick else 5.0)
    figures = [
        figure(
            f"world_step_{s}",
            r["world_steps_per_s"],
            "steps/s",
            r["bare_mj_step_per_s"],
            "bare mj_step",
            ratio=r["overhead_ratio"],
        )
        for s, r in res["scenes"].items()
    ]
    return {"figures": figures, "detail": res}


if __name__ == "__main__":  # pragma: no cover
    import json

    from cosim.sim.scenes import SCENES

    print(json.dumps(bench_world(list(SCENES), 5.0)))
