"""The dataset's privileged expert (cosim/dataset/privileged_expert.py): outline geometry, frames,
what it reads, and that its labels match the full-sensor expert's on the same attempt plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.dataset.compare_experts import label_difference
from cosim.dataset.generate import GenSettings, plan_attempt, run_attempt
from cosim.dataset.privileged_expert import (
    OUTLINE_STEP_M,
    PrivilegedControllerNode,
    obstacle_outline_points,
    to_base_frame,
)
from cosim.sim.scenes import Footprint

SMALL = dict(
    width=160,
    height=120,
    distance_m=(1.0, 1.2),
    bearing_deg=(-10.0, 10.0),
    heading_deg=(-10.0, 10.0),
    timeout_s=20.0,
    chunk_size=1,
)


class _Build:
    room = (-2.0, -1.0, 3.0, 2.0)
    obstacles = [
        Footprint("box", 1.0, 0.5, 0.3, 0.2, 0.1),
        Footprint("rug", -1.0, 0.0, 0.0, 0.5, 0.5, height=0.01),  # under the LiDAR's band
    ]


def _on_rectangle(pts: np.ndarray, fp: Footprint) -> np.ndarray:
    """Distance of each point to the rectangle's outline."""
    d = pts - [fp.x, fp.y]
    c, s = math.cos(fp.yaw), math.sin(fp.yaw)
    lx, ly = np.abs(c * d[:, 0] + s * d[:, 1]), np.abs(-s * d[:, 0] + c * d[:, 1])
    inside = (lx <= fp.hx + 1e-9) & (ly <= fp.hy + 1e-9)
    return np.where(inside, np.minimum(fp.hx - lx, fp.hy - ly), np.hypot(lx - fp.hx, ly - fp.hy))


def test_outline_points_lie_on_obstacles_and_walls_densely_and_skip_flat_ones():
    pts = obstacle_outline_points(_Build())
    box, rug = _Build.obstacles
    xmin, ymin, xmax, ymax = _Build.room
    on_box = _on_rectangle(pts, box) < 1e-9
    on_wall = (
        np.isclose(pts[:, 0], xmin) | np.isclose(pts[:, 0], xmax) | np.isclose(pts[:, 1], ymin)
    ) | np.isclose(pts[:, 1], ymax)
    assert np.all(on_box | on_wall)  # nothing off an outline
    assert not np.any(_on_rectangle(pts, rug) < 1e-6)  # a 1 cm rug is not an obstacle
    # every corner is a point, and consecutive points of an outline are at most a step apart
    for corner in box.corners():
        assert np.min(np.hypot(*(pts - corner).T)) < 1e-9
    ring = pts[on_box]
    gaps = np.hypot(*np.diff(np.vstack([ring, ring[:1]]), axis=0).T)
    assert gaps.max() <= OUTLINE_STEP_M + 1e-9
    perimeter = 4 * (box.hx + box.hy)
    assert len(ring) == pytest.approx(perimeter / OUTLINE_STEP_M, abs=4)


def test_to_base_frame_rotates_translates_and_crops():
    world = np.array([[1.0, 2.0], [0.0, 1.0], [5.0, 5.0]])
    # robot at (1, 1) facing +y: (1, 2) is 1 m ahead, (0, 1) is 1 m to its left; (5, 5) is cropped
    base = to_base_frame(world, (1.0, 1.0, math.pi / 2), radius=3.0)
    np.testing.assert_allclose(base, [[1.0, 0.0], [0.0, 1.0]], atol=1e-12)


def test_privileged_controller_reads_no_sensor_topic():
    names = {i.name for i in PrivilegedControllerNode.inputs}
    assert not names & {"odom", "livox/imu", "livox/lidar"}
    assert {"dock/plan", "dock/start", "battery_state"} <= names


@pytest.mark.integration
def test_privileged_attempt_runs_without_lidar_or_render_state_and_matches_the_sensor_expert(monkeypatch):
    from bridge.transport import LocalBus

    keys: dict[str, int] = {}
    deliver = LocalBus.deliver

    def counting(self, key, payload, tag):
        keys[key] = keys.get(key, 0) + 1
        deliver(self, key, payload, tag)

    monkeypatch.setattr(LocalBus, "deliver", counting)
    s = GenSettings(**SMALL)
    plan = plan_attempt(7, 0, 0, ["study"], s)
    sample, failure = run_attempt(plan, s, 7)
    assert failure is None and sample.meta["success"]
    assert not any(k.endswith(("livox/lidar", "livox/imu")) for k in keys)
    # /sim/state feeds the camera only until the start frame is taken (a few ticks of ~5 s)
    ticks = keys["sim/clock"] if "sim/clock" in keys else max(keys.values())
    assert 0 < keys.get("sim/state", 0) < 0.1 * ticks
    keys.clear()
    ref, failure = run_attempt(plan, GenSettings(**{**SMALL, "expert": "sensors"}), 7)
    assert failure is None and ref.meta["success"]
    assert any(k.endswith("livox/lidar") for k in keys)
    diff = label_difference(
        {"path_xy": sample.path_xy, "path_yaw": sample.path_yaw},
        {"path_xy": ref.path_xy, "path_yaw": ref.path_yaw},
    )
    assert diff["mean_m"] < 0.03 and diff["final_m"] < 0.03, diff
    # the start frame is the same picture: the experts differ only after docking starts
    assert sample.rgb.tobytes() == ref.rgb.tobytes() and sample.depth.tobytes() == ref.depth.tobytes()


def test_compare_summary_counts_outcomes_costs_and_label_differences():
    from cosim.dataset.compare_experts import summarise

    path = np.stack([np.linspace(0.1, 2.0, 32), np.zeros(32)], 1)
    yaw = np.zeros(32)

    def row(i, expert, ok=True, shift=0.0, cpu=1.0, failure=None):
        r = {"id": i, "expert": expert, "scene": "study", "cpu_s": cpu, "wall_s": cpu, "success": ok}
        r["failure"] = failure
        if ok:
            r.update(
                sim_s=10.0,
                final_position_error_m=0.01,
                final_heading_error_deg=0.5,
                path_xy=(path + [0.0, shift]).tolist(),
                path_yaw=(yaw + shift).tolist(),
            )
        return r

    rows = [
        row(0, "privileged", cpu=1.0),
        row(0, "sensors", shift=0.01, cpu=2.0),
        row(1, "privileged", cpu=1.0),
        row(1, "sensors", shift=0.05, cpu=2.0),
        row(2, "privileged", cpu=1.0),
        row(2, "sensors", ok=False, cpu=4.0, failure="stalled"),
    ]
    s = summarise(rows)
    assert s["plans"] == 3 and s["both_docked"] == 2
    assert s["outcome_differs"] == [{"id": 2, "privileged": None, "sensors": "stalled"}]
    assert s["experts"]["sensors"]["failures"] == {"stalled": 1}
    assert s["mean_label_difference_m"] == pytest.approx(0.03)  # (1 cm + 5 cm) / 2, every point shifted
    assert s["label_difference"]["max_m"]["max"] == pytest.approx(0.05)
    assert s["privileged_meets_label_goal"] is False  # 3 cm is not under 2 cm
    # CPU per docked sample: 3 s / 3 vs 8 s / 2
    assert s["cpu_ratio_privileged_over_sensors"] == pytest.approx(1.0 / 4.0)
