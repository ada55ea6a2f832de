"""Controller and EKF cost figures, each with its baseline measured in the same run.

* controller cycle (``DwaController.compute``) on a full 20,000-point LiDAR frame of a room
  with clutter, against a bare numpy pass over the same points (range + crop mask, the least
  any consumer of the frame must do): the ratio says what the DWA costs beyond touching the data;
* EKF: one ``predict + update_gyro`` (200 Hz IMU path) and one ``predict + update_odom``,
  against a bare 6x6 ``F P F^T + Q`` in numpy (the floor of any covariance propagation).

The controller figure is the median over ``repeats`` cycles, each on a *fresh copy* of the frame
(``controller_cycle_s``: the per-frame obstacle cache misses, the worst case) and on the same frame
(``controller_cycle_cached_s``: 2-3 of every 3 cycles when a 10 Hz LiDAR feeds a 25 Hz controller).
With ``--reference PATH`` (a ``dwa.py`` of an earlier version, e.g. from ``git show``) the
reference controller runs interleaved with the current one on the same inputs, so both see the
same machine load, and the speed-up is reported as a ratio of medians.

``cosim bench controller`` reports it (:func:`section`); on its own:
``python -m cosim.bench.control [--reference /tmp/dwa_ref.py]`` (prints JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cosim.bench.figures import figure, load_reference_module
from policies.control.dwa import DwaController, DwaParams
from policies.control.ekf import PlanarEkf


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def synthetic_lidar_frame(rng: np.random.Generator, n_points: int = 20000) -> np.ndarray:
    """A 6 m x 5 m room's walls plus eight 0.3 m boxes, sampled as (N, 2) points in base_link."""
    n_wall = int(n_points * 0.8)
    t = rng.uniform(0, 1, n_wall)
    side = rng.integers(0, 4, n_wall)
    x = np.where(
        side == 0, -1.0 + 6.0 * t, np.where(side == 1, 5.0, np.where(side == 2, 5.0 - 6.0 * t, -1.0))
    )
    y = np.where(
        side == 0, -2.5, np.where(side == 1, -2.5 + 5.0 * t, np.where(side == 2, 2.5, 2.5 - 5.0 * t))
    )
    walls = np.stack([x, y], 1)
    n_box = n_points - n_wall
    centres = rng.uniform([0.6, -2.0], [4.5, 2.0], size=(8, 2))
    which = rng.integers(0, 8, n_box)
    ang = rng.uniform(0, 2 * math.pi, n_box)
    boxes = (
        centres[which]
        + 0.15
        * np.stack([np.cos(ang), np.sin(ang)], 1)
        / np.maximum(np.abs(np.cos(ang)), np.abs(np.sin(ang)))[:, None]
    )
    pts = np.concatenate([walls, boxes]) + rng.normal(0, 0.01, (n_points, 2))
    return pts


def bench_controller(
    n_points: int = 20000, repeats: int = 30, seed: int = 0, reference: str | Path | None = None
) -> dict:
    """Median seconds per call and ratios; see the module docstring."""
    rng = np.random.default_rng(seed)
    pts = synthetic_lidar_frame(rng, n_points)
    n = 200
    path_xy = np.stack([np.linspace(0, 4, n), np.zeros(n)], 1)
    path_yaw = np.zeros(n)
    ctl = DwaController(DwaParams())
    ref = None
    if reference is not None:
        mod = load_reference_module(reference, "dwa_reference", "bench_control")
        ref = mod.DwaController(mod.DwaParams())
    reach = 2.0 + 0.42 + 0.35

    def cycle(c=ctl, frame=pts):
        c.reset()
        return c.compute((0.0, 0.0, 0.0), (0.2, 0.0), path_xy, path_yaw, frame)

    def bare():
        r2 = np.einsum("ij,ij->i", pts, pts)
        return pts[r2 <= reach * reach]

    # Interleaved: fresh frame (cache miss), same frame (cache hit), reference, bare numpy pass.
    frames = [pts.copy() for _ in range(repeats + 1)]
    runs: dict[str, list[float]] = {"new_frame": [], "cached": [], "reference": [], "bare": []}
    for i in range(repeats + 1):
        jobs = [("new_frame", lambda i=i: cycle(frame=frames[i])), ("cached", cycle), ("bare", bare)]
        if ref is not None:
            jobs.append(("reference", lambda i=i: cycle(c=ref, frame=frames[i])))
        for name, fn in jobs:
            t0 = time.perf_counter()
            fn()
            if i:  # the first round is the warm-up
                runs[name].append(time.perf_counter() - t0)
    t_ctl = float(np.median(runs["new_frame"]))
    t_cached = float(np.median(runs["cached"]))
    t_bare = float(np.median(runs["bare"]))
    v, w, info = cycle()
    out_ref = {}
    if ref is not None:
        t_ref = float(np.median(runs["reference"]))
        v_ref, w_ref, info_ref = cycle(c=ref)
        out_ref = {
            "reference": str(reference),
            "reference_cycle_s": t_ref,
            "speedup_vs_reference": t_ref / t_ctl,
            "speedup_cached_vs_reference": t_ref / t_cached,
            "same_decision_as_reference": bool(
                info["mode"] == info_ref["mode"] and abs(v - v_ref) <= 1e-6 and abs(w - w_ref) <= 1e-6
            ),
        }

    ekf = PlanarEkf()
    ekf.update_odom(0.2, 0.1)
    P = np.eye(6)
    F = np.eye(6)
    Q = np.eye(6) * 1e-4

    def gyro_step():
        ekf.predict(0.005)
        ekf.update_gyro(0.1)

    def odom_step():
        ekf.predict(0.02)
        ekf.update_odom(0.2, 0.1)

    def bare_cov():
        return F @ P @ F.T + Q

    t_gyro = _median_time(gyro_step, repeats * 20)
    t_odom = _median_time(odom_step, repeats * 20)
    t_cov = _median_time(bare_cov, repeats * 20)
    return {
        "n_points": n_points,
        "points_after_crop_and_voxel": info["n_points"],
        "controller_cycle_s": t_ctl,
        "controller_cycle_cached_s": t_cached,
        "bare_numpy_pass_s": t_bare,
        "controller_vs_bare_ratio": t_ctl / t_bare,
        "control_period_s": ctl.params.control_period_s,
        "controller_duty_cycle": t_ctl / ctl.params.control_period_s,
        **out_ref,
        "ekf_predict_gyro_s": t_gyro,
        "ekf_predict_odom_s": t_odom,
        "bare_cov_propagation_s": t_cov,
        "ekf_gyro_vs_bare_ratio": t_gyro / t_cov,
        "ekf_gyro_rate_capacity_hz": 1.0 / t_gyro,
    }


def section(quick: bool = False) -> dict[str, Any]:
    res = bench_controller(repeats=5 if quick else 30)
    figures = [
        figure(
            "dwa_cycle",
            res["controller_cycle_s"] * 1e3,
            "ms",
            res["bare_numpy_pass_s"] * 1e3,
            "bare numpy crop of the same cloud",
            goal=f"<= {res['control_period_s'] * 1e3:.0f} ms (period)",
            met=res["controller_cycle_s"] <= res["control_period_s"],
        ),
        figure(
            "ekf_gyro_step",
            res["ekf_predict_gyro_s"] * 1e6,
            "us",
            res["bare_cov_propagation_s"] * 1e6,
            "bare F P F^T + Q",
        ),
    ]
    return {"figures": figures, "detail": res}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="controller and EKF cost figures (JSON)")
    ap.add_argument("--reference", help="an earlier dwa.py to time interleaved with the current one")
    ap.add_argument("--repeats", type=int, default=30)
    a = ap.parse_args()
    print(json.dumps(bench_controller(repeats=a.repeats, reference=a.reference), indent=2))
