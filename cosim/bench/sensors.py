"""Sensor benchmarks: full sensor frame vs the bare MuJoCo call it is built on, same run.

``bench_camera``: one RGB-D frame (render colour + depth, imperfections, encode both to the
bytes of the ROS Image ``data`` fields) vs bare ``Renderer.render()`` of colour and depth of
the same scene with the same renderer settings. ``bench_lidar``: one 100 ms MID-360 frame
(pattern, angular noise, cast in slices, range noise, filters, encode to PointCloud2 bytes) vs
one bare ``mj_multiRay`` of the same number of rays. Full and bare runs are interleaved and
medians reported, so load from other processes hits both alike. The figures are ratios
(goal <= 1.5), reported by :func:`section` as ``cosim bench sensors``.

``bench_lidar(reference=PATH)`` also times a reference ``lidar.py`` (an earlier version, e.g.
from ``git show``) in the same interleaved loop, on its own copy of the scene, and reports its
ratio to the same bare call: before / after figures from one run. Command line:
``python -m cosim.bench.sensors [--lidar-only] [--lidar-reference /tmp/lidar_ref.py]``.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
from typing import Any

import mujoco
import numpy as np

from cosim.bench.figures import figure, load_reference_module
from cosim.sim.sensors.d455 import D455, D455Config, RenderQuality, gl_backend
from cosim.sim.sensors.lidar import Mid360, Mid360Config, ScanPattern, encode_points

log = logging.getLogger(__name__)

__all__ = ["bench_scene_xml", "bench_camera", "bench_lidar", "section"]


SENSOR_RATIO_GOAL = 1.5
"""Most a sensor frame may cost over the bare MuJoCo call it is built on."""


def bench_scene_xml(n_boxes: int = 17, n_lights: int = 3, seed: int = 0) -> str:
    """A 6 m x 6 m room with ``n_boxes`` boxes, shadow-casting lights and a robot carrying the
    internals.md sensor names (used when no scene model is given)."""
    rng = np.random.default_rng(seed)
    boxes = []
    for i in range(n_boxes):
        x, y = rng.uniform(-2.6, 2.6, 2)
        if abs(x) < 0.6 and abs(y) < 0.6:
            x += 1.2
        sx, sy, sz = rng.uniform(0.1, 0.4, 3)
        r, g, b = rng.uniform(0.1, 0.9, 3)
        boxes.append(
            f'<geom name="clutter_{i}" type="box" pos="{x:.3f} {y:.3f} {sz:.3f}" size="{sx:.3f} {sy:.3f} '
            f'{sz:.3f}" euler="0 0 {rng.uniform(0, 90):.1f}" rgba="{r:.2f} {g:.2f} {b:.2f} 1"/>'
        )
    lights = "".join(
        f'<light pos="{rng.uniform(-2, 2):.2f} {rng.uniform(-2, 2):.2f} 2.8" dir="0 0 -1" '
        f'castshadow="true" diffuse="0.5 0.5 0.5"/>'
        for _ in range(n_lights)
    )
    return f"""
<mujoco>
  <visual><global offwidth="1280" offheight="800"/><quality shadowsize="1024"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1=".6 .6 .6" rgb2=".4 .4 .4"/>
    <material name="floor_mat" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    {lights}
    <geom name="floor" type="plane" size="3 3 0.1" material="floor_mat"/>
    <geom name="wall_n" type="box" pos="0 3.05 1.5" size="3 0.05 1.5" rgba="0.8 0.8 0.7 1"/>
    <geom name="wall_s" type="box" pos="0 -3.05 1.5" size="3 0.05 1.5" rgba="0.8 0.8 0.7 1"/>
    <geom name="wall_e" type="box" pos="3.05 0 1.5" size="0.05 3 1.5" rgba="0.7 0.8 0.8 1"/>
    <geom name="wall_w" type="box" pos="-3.05 0 1.5" size="0.05 3 1.5" rgba="0.7 0.8 0.8 1"/>
    {"".join(boxes)}
    <body name="base_link" pos="-1.5 0 0">
      <freejoint name="base_free"/>
      <geom name="chassis" type="box" size="0.3 0.2 0.1" pos="0 0 0.15" rgba="0.2 0.2 0.2 1"/>
      <camera name="d455_color" pos="0.3 0 0.35" xyaxes="0 -1 0 0 0 1" fovy="60"/>
      <site name="d455_depth" pos="0.3 0.059 0.35" xyaxes="0 -1 0 0 0 1"/>
      <site name="mid360" pos="0 0 0.45"/>
    </body>
  </worldbody>
</mujoco>"""


def _model(model: mujoco.MjModel | None) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = model if model is not None else mujoco.MjModel.from_xml_string(bench_scene_xml())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _median_ms(xs: list[float]) -> float:
    return 1e3 * statistics.median(xs)


def bench_camera(
    model: mujoco.MjModel | None = None,
    config: D455Config | None = None,
    frames: int = 10,
    warmup: int = 2,
    seed: int = 0,
) -> dict[str, Any]:
    """RGB-D frame vs bare colour + depth ``Renderer.render()`` of the same scene; ratio."""
    model, data = _model(model)
    cfg = config or D455Config()
    cam = D455(model, data, cfg, rng=np.random.default_rng(seed))
    cam.renderer  # noqa: B018 - made before timing, as the baseline's is
    # The baseline is mujoco's own Renderer on the same model copy (the D455 renders through
    # cosim.sim.sensors.offscreen, which is checked bit for bit against it).
    r = mujoco.Renderer(model, cfg.height, cfg.width)

    def full(k: int) -> int:
        cam._update_scene()
        img = cam.render_color(k / cfg.color_rate_hz, update=False)
        z = cam.render_aligned_depth(update=False)
        return len(img.tobytes() if img is not None else b"") + len(z.tobytes() if z is not None else b"")

    def bare() -> None:
        r.update_scene(data, camera=cam.cam_id)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(cfg.quality.shadows)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(cfg.quality.reflections)
        r.render()
        r.enable_depth_rendering()
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        r.render()
        r.disable_depth_rendering()

    t_full, t_bare = [], []
    for k in range(warmup + frames):
        t0 = time.perf_counter()
        bare()
        t1 = time.perf_counter()
        nbytes = full(k)
        t2 = time.perf_counter()
        if k >= warmup:
            t_bare.append(t1 - t0)
            t_full.append(t2 - t1)
    out = {
        "what": "d455_rgbd_frame",
        "width": cfg.width,
        "height": cfg.height,
        "shadows": cfg.quality.shadows,
        "shadow_size": cfg.quality.shadow_size,
        "frames": frames,
        "bytes_per_frame": nbytes,
        "frame_ms": _median_ms(t_full),
        "bare_render_ms": _median_ms(t_bare),
        "gl_backend": gl_backend(),
    }
    out["ratio"] = out["frame_ms"] / out["bare_render_ms"]
    cam.close()
    r.close()
    return out


def bench_camera_shadows(model: mujoco.MjModel | None = None, frames: int = 5) -> list[dict[str, Any]]:
    """Bare colour render cost by shadow setting (the quality trade-off), same run."""
    out = []
    for q in (
        RenderQuality(shadows=False),
        RenderQuality(shadows=True, shadow_size=1024),
        RenderQuality(shadows=True, shadow_size=2048),
    ):
        m, d = _model(model)
        cam = D455(m, d, D455Config(quality=q), rng=0)
        ts = []
        for k in range(frames + 1):
            t0 = time.perf_counter()
            cam.render_clean_color()
            if k:
                ts.append(time.perf_counter() - t0)
        out.append({"shadows": q.shadows, "shadow_size": q.shadow_size, "color_render_ms": _median_ms(ts)})
        cam.close()
    return out


def bench_lidar(
    model: mujoco.MjModel | None = None,
    config: Mid360Config | None = None,
    frames: int = 10,
    slices: int = 10,
    warmup: int = 1,
    seed: int = 0,
    reference: str | None = None,
) -> dict[str, Any]:
    """MID-360 frame (``slices`` slices per sweep) vs bare mj_multiRay.

    The world ticks at 50 Hz, so a run casts 5 slices a sweep; the default 10 (a 100 Hz world)
    is the stricter setting: every slice adds a cast call and its bookkeeping.
    """
    model, data = _model(model)
    cfg = config or Mid360Config()
    lidar = Mid360(model, data, cfg, rng=np.random.default_rng(seed))
    ref = None
    if reference is not None:
        mod = load_reference_module(reference, "lidar_reference", "bench_sensors")
        ref = mod.Mid360(model, data, mod.Mid360Config(**vars(cfg)), rng=np.random.default_rng(seed))
    n = cfg.points_per_frame
    pos, R = lidar.sensor_pose()
    vec = (ScanPattern(cfg).directions(0, n) @ R.T).ravel()
    gid = np.empty(n, np.int32)
    dist = np.empty(n)
    period = 1.0 / cfg.rate_hz

    def bare() -> None:
        mujoco.mj_multiRay(
            model, data, pos, vec, lidar.geomgroup, 1, lidar.exclude_body, gid, dist, None, n, cfg.max_range_m
        )

    def full(sensor, k: int) -> bytes:
        for s in range(slices):
            sensor.scan_slice(k * period + s * period / slices, k * period + (s + 1) * period / slices)
        return encode_points(sensor.frame())

    t_full, t_bare, t_ref = [], [], []
    npts = 0
    for k in range(warmup + frames):
        t0 = time.perf_counter()
        bare()
        t1 = time.perf_counter()
        buf = full(lidar, k)
        t2 = time.perf_counter()
        if ref is not None:
            buf_ref = full(ref, k)
            t_ref.append(time.perf_counter() - t2)
            if buf_ref != buf:
                log.warning("bench_lidar: frame %d differs from the reference's", k)
        if k >= warmup:
            t_bare.append(t1 - t0)
            t_full.append(t2 - t1)
            npts = len(buf) // 16
    out = {
        "what": "mid360_frame",
        "rays": n,
        "points": npts,
        "slices": slices,
        "frames": frames,
        "frame_ms": _median_ms(t_full),
        "bare_multiray_ms": _median_ms(t_bare),
    }
    out["ratio"] = out["frame_ms"] / out["bare_multiray_ms"]
    if ref is not None:
        out["reference"] = reference
        out["reference_frame_ms"] = _median_ms(t_ref[warmup:])
        out["reference_ratio"] = out["reference_frame_ms"] / out["bare_multiray_ms"]
    return out


def section(quick: bool = False) -> dict[str, Any]:
    # 40 interleaved frames: with 10 the medians of two ~30 ms llvmpipe renders swing by 10 %
    cam = bench_camera(frames=3 if quick else 40, warmup=1 if quick else 2)
    lid = bench_lidar(frames=3 if quick else 80)
    g = SENSOR_RATIO_GOAL
    figures = [
        figure(
            "d455_rgbd_frame",
            cam["frame_ms"],
            "ms",
            cam["bare_render_ms"],
            "bare Renderer.render colour+depth",
            goal=f"ratio <= {g}",
            met=cam["ratio"] <= g,
        ),
        figure(
            "mid360_frame",
            lid["frame_ms"],
            "ms",
            lid["bare_multiray_ms"],
            "bare mj_multiRay, same rays",
            goal=f"ratio <= {g}",
            met=lid["ratio"] <= g,
        ),
    ]
    return {"figures": figures, "detail": {"camera": cam, "lidar": lid}}


if __name__ == "__main__":  # quick manual run: python -m cosim.bench.sensors
    import json

    ap = argparse.ArgumentParser(description="sensor frame vs bare MuJoCo call (JSON)")
    ap.add_argument("--lidar-only", action="store_true", help="skip the camera benchmarks")
    ap.add_argument("--lidar-reference", help="an earlier lidar.py to time in the same loop")
    ap.add_argument("--frames", type=int, default=10)
    a = ap.parse_args()
    lidar = bench_lidar(frames=a.frames, reference=a.lidar_reference)
    if a.lidar_only:
        print(json.dumps({"lidar": lidar}))
    else:
        print(json.dumps({"camera": bench_camera(), "lidar": lidar, "shadows": bench_camera_shadows()}))
