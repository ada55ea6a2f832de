"""DWA golden decisions: the optimised controller must decide as the original implementation did.

``tests/data/dwa_golden.npz`` holds ``(v, w, mode)`` and the scalar ``info`` fields of the
*original* (pre-optimisation, commit 9ddb9c4) ``DwaController`` on seeded scenarios: random
clutter around straight and curved plans with full 20,000-point frames, in-place rotations,
final approaches, blocked cases, the dock's ignore region, and three closed-loop drives whose
LiDAR frame is held for 2-3 control cycles (as a 10 Hz LiDAR feeds a 25 Hz controller, which
exercises the per-frame cache). Closed-loop drives are replayed open loop: the recorded poses
and velocities are fed to the controller under test, so one tiny deviation cannot snowball.

The optimisation is exact (no distance grid): modes must match in every case, ``(v, w)`` within
1e-6, ``n_points`` exactly, clearances within 1e-6 m.

Regenerate ONLY from the original code (never from the code under test)::

    git show 9ddb9c4:policies/control/dwa.py > /tmp/dwa_ref.py
    PYTHONPATH=. .venv/bin/python tests/test_dwa_golden.py --regenerate --reference /tmp/dwa_ref.py
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from bridge.geometry import poses_from_frame
from policies.control import dwa as dwa_under_test
from policies.expert.vpg import plan_vpg

GOLDEN = Path(__file__).parent / "data" / "dwa_golden.npz"
INFO_KEYS = ("n_points", "min_clearance_m", "remaining_m", "segment", "traj_clearance_m")


# ----------------------------------------------------------------------------- scenario building
def _to_base(pose, pts_world: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = pts_world - np.array(pose[:2])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def _box_pts(cx: float, cy: float, hx: float, hy: float, step: float = 0.01) -> np.ndarray:
    xs, ys = np.arange(-hx, hx + 1e-9, step), np.arange(-hy, hy + 1e-9, step)
    p = np.concatenate(
        [
            np.stack([xs, np.full_like(xs, -hy)], 1),
            np.stack([xs, np.full_like(xs, hy)], 1),
            np.stack([np.full_like(ys, -hx), ys], 1),
            np.stack([np.full_like(ys, hx), ys], 1),
        ]
    )
    return p + [cx, cy]


def _room_frame(rng: np.random.Generator, n: int, boxes: np.ndarray, half: tuple[float, float]) -> np.ndarray:
    """``n`` points in base_link: room walls (a box of half extents ``half`` around a random
    centre) and square obstacles of 0.1-0.4 m at ``boxes`` (centre xy rows), plus 1 cm noise."""
    n_box = n // 4 if len(boxes) else 0
    n_wall = n - n_box
    cx, cy = rng.uniform(-0.5, 1.5), rng.uniform(-0.4, 0.4)
    hx, hy = half
    t = rng.uniform(-1, 1, n_wall)
    side = rng.integers(0, 4, n_wall)
    x = np.select([side == 0, side == 1, side == 2], [cx + hx * t, cx + hx, cx + hx * t], cx - hx)
    y = np.select([side == 0, side == 1, side == 2], [cy - hy, cy + hy * t, cy + hy], cy + hy * t)
    parts = [np.stack([x, y], 1)]
    if n_box:
        sizes = rng.uniform(0.05, 0.2, len(boxes))
        which = rng.integers(0, len(boxes), n_box)
        ang = rng.uniform(0, 2 * math.pi, n_box)
        u = np.stack([np.cos(ang), np.sin(ang)], 1)
        u /= np.maximum(np.abs(u[:, 0]), np.abs(u[:, 1]))[:, None]
        parts.append(boxes[which] + sizes[which, None] * u)
    pts = np.concatenate(parts)
    return pts + rng.normal(0, 0.01, pts.shape)


def _path(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, np.ndarray]:
    n = 150
    if kind == "straight":
        length = rng.uniform(0.5, 4.0)
        xy = np.stack([np.linspace(0, length, n), np.zeros(n)], 1)
        return xy, np.zeros(n)
    # constant-curvature arc
    k = rng.uniform(-0.8, 0.8)
    s = np.linspace(0, rng.uniform(1.0, 3.5), n)
    th = k * s
    if abs(k) < 1e-6:
        xy = np.stack([s, np.zeros(n)], 1)
    else:
        xy = np.stack([np.sin(th) / k, (1 - np.cos(th)) / k], 1)
    return xy, th


def single_cases(seed: int = 20240611) -> list[dict[str, Any]]:
    """Fresh-controller single calls; each case is a dict of compute() arguments."""
    rng = np.random.default_rng(seed)
    cases: list[dict[str, Any]] = []
    # Random clutter around straight and curved plans, full MID-360-sized frames.
    for i in range(70):
        xy, yaw = _path(rng, "straight" if i % 2 else "arc")
        nb = int(rng.integers(0, 10))
        # boxes near the path (some on it), in base_link = path frame at the start pose
        along = rng.integers(0, len(xy), nb)
        boxes = xy[along] + rng.normal(0, 0.45, (nb, 2))
        pts = _room_frame(rng, 20000, boxes, (rng.uniform(1.5, 3.5), rng.uniform(1.2, 2.5)))
        pose = (0.0, float(rng.normal(0, 0.03)), float(rng.normal(0, 0.1)))
        pts = _to_base(pose, pts)  # the frame was generated in the path frame
        vel = (float(rng.uniform(0.0, 0.35)), float(rng.uniform(-0.6, 0.6)))
        region = None
        if i % 7 == 3:
            region = dwa_under_test.BoxRegion(*boxes[0], 0.3, 0.2, 0.2) if nb else None
        cases.append(dict(pose=pose, velocity=vel, path_xy=xy, path_yaw=yaw, obstacles_xy=pts, region=region))
    # In-place rotations at the start of a VPG plan (robot facing away from the dock), clutter near.
    for _ in range(25):
        robot = (
            float(rng.uniform(1.5, 2.5)),
            float(rng.uniform(-1, 1)),
            float(rng.uniform(-math.pi, math.pi)),
        )
        xy, yaw = poses_from_frame(robot, *plan_vpg(robot, (0.0, 0.0, 0.0), 0.35))
        nb = int(rng.integers(1, 6))
        boxes = np.array(robot[:2]) + rng.uniform(-0.9, 0.9, (nb, 2))
        pts_w = _room_frame(rng, 8000, boxes, (3.0, 2.0)) + np.array(robot[:2])
        vel = (float(rng.uniform(0.0, 0.1)), float(rng.uniform(-1.0, 1.0)))
        cases.append(
            dict(pose=robot, velocity=vel, path_xy=xy, path_yaw=yaw, obstacles_xy=_to_base(robot, pts_w))
        )
    # Final approach: within the last 8 cm of the last segment, obstacles ahead or not.
    for i in range(25):
        xy = np.stack([np.linspace(0, 2, 100), np.zeros(100)], 1)
        pose = (2.0 - float(rng.uniform(0.0, 0.085)), float(rng.normal(0, 0.004)), float(rng.normal(0, 0.01)))
        gap = rng.uniform(0.30, 0.5)
        wall = np.stack([np.full(300, pose[0] + gap), np.linspace(-1.5, 1.5, 300)], 1)
        pts = _to_base(pose, wall) if i % 3 else np.zeros((0, 2))
        region = dwa_under_test.BoxRegion(gap + 0.1, 0.0, 0.0, 0.15, 0.4) if i % 5 == 1 else None
        vel = (float(rng.uniform(0, 0.06)), float(rng.normal(0, 0.05)))
        cases.append(
            dict(pose=pose, velocity=vel, path_xy=xy, path_yaw=np.zeros(100), obstacles_xy=pts, region=region)
        )
    # Blocked: a wall just ahead of the bumper, or boxes all around.
    for i in range(20):
        xy = np.stack([np.linspace(0, 2, 100), np.zeros(100)], 1)
        if i % 2:
            d = rng.uniform(0.31, 0.45)
            pts = np.stack([np.full(400, d), np.linspace(-2, 2, 400)], 1)
        else:
            ring = rng.uniform(0.36, 0.5)
            ang = rng.uniform(0, 2 * math.pi, 3000)
            pts = (
                ring
                * np.stack([np.cos(ang), np.sin(ang)], 1)
                / np.maximum(np.abs(np.cos(ang)), np.abs(np.sin(ang)))[:, None]
            )
        vel = (float(rng.uniform(0, 0.35)), float(rng.uniform(-0.5, 0.5)))
        cases.append(
            dict(pose=(0.0, 0.0, 0.0), velocity=vel, path_xy=xy, path_yaw=np.zeros(100), obstacles_xy=pts)
        )
    return cases


def _dock_region(pose):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = -0.2 - pose[0], -pose[1]
    return dwa_under_test.BoxRegion(c * dx + s * dy, -s * dx + c * dy, -pose[2], 0.25, 0.35)


def sequences() -> list[dict[str, Any]]:
    """Closed-loop drives: start pose, plan, world obstacles, optional dock region, steps."""
    rng = np.random.default_rng(7)
    n = 200
    straight = np.stack([np.linspace(0, 4, n), np.zeros(n)], 1)
    clutter = np.concatenate([_box_pts(*rng.uniform([0.8, -1.0], [3.5, 1.0]), 0.1, 0.1) for _ in range(8)])
    walls = np.concatenate([_box_pts(2.0, 0.0, 3.0, 1.6, step=0.02)])
    robot = (2.0, 1.0, 0.5)
    pxy, pyaw = poses_from_frame(robot, *plan_vpg(robot, (0.0, 0.0, 0.0), 0.35))
    dock = np.concatenate([_box_pts(-0.2, 0.0, 0.2, 0.3), _box_pts(0.5, 1.8, 3.5, 2.6, step=0.02)])
    return [
        dict(
            start=(0.0, 0.0, 0.0),
            path_xy=straight,
            path_yaw=np.zeros(n),
            world=np.concatenate([clutter, walls]),
            region=False,
            steps=260,
        ),
        dict(
            start=(0.0, 0.05, 0.0),
            path_xy=straight,
            path_yaw=np.zeros(n),
            world=np.concatenate([_box_pts(2.0, 0.05, 0.2, 0.2), walls]),
            region=False,
            steps=330,
        ),
        dict(start=robot, path_xy=pxy, path_yaw=pyaw, world=dock, region=True, steps=420),
    ]


def _frame_due(step: int) -> bool:
    return step % 5 in (0, 2)  # frames held for 2, 3, 2, 3, ... control cycles


def _frame(seq_idx: int, frame_idx: int, pose, world: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng([seq_idx, frame_idx])
    return _to_base(pose, world + rng.normal(0, 0.005, world.shape))


# ----------------------------------------------------------------------------- record / compare
def _row(v: float, w: float, info: dict[str, Any]) -> tuple:
    return (v, w, info["mode"], *(float(info.get(k, np.nan)) for k in INFO_KEYS))


def run_single(mod: ModuleType) -> list[tuple]:
    rows = []
    for c in single_cases():
        ctl = mod.DwaController(mod.DwaParams())
        region = c.get("region")
        if region is not None and mod is not dwa_under_test:
            region = mod.BoxRegion(region.cx, region.cy, region.yaw, region.half_length, region.half_width)
        v, w, info = ctl.compute(
            c["pose"], c["velocity"], c["path_xy"], c["path_yaw"], c["obstacles_xy"], region
        )
        rows.append(_row(v, w, info))
    return rows


def run_sequences(mod: ModuleType, recorded: dict[str, np.ndarray] | None = None) -> tuple[list, np.ndarray]:
    """Drive (recorded None) or replay recorded (pose, velocity) inputs; returns rows and inputs."""
    rows, inputs = [], []
    row_i = 0
    for si, seq in enumerate(sequences()):
        ctl = mod.DwaController(mod.DwaParams())
        p = ctl.params
        x, y, th = seq["start"]
        v = w = 0.0
        obs, fi = None, -1
        for step in range(seq["steps"]):
            if recorded is not None:
                if row_i >= len(recorded["inputs"]) or recorded["seq"][row_i] != si:
                    break
                x, y, th, v, w = (float(a) for a in recorded["inputs"][row_i])
            if _frame_due(step) or obs is None:
                fi += 1
                obs = _frame(si, fi, (x, y, th), seq["world"])
            region = None
            if seq["region"]:
                r = _dock_region((x, y, th))
                region = mod.BoxRegion(r.cx, r.cy, r.yaw, r.half_length, r.half_width)
            vc, wc, info = ctl.compute((x, y, th), (v, w), seq["path_xy"], seq["path_yaw"], obs, region)
            rows.append(_row(vc, wc, info))
            inputs.append((si, x, y, th, v, w))
            row_i += 1
            if recorded is None:
                v, w = vc, wc
                dt = p.control_period_s
                x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + w * dt
                if info["goal_reached"]:
                    break
    return rows, np.array(inputs, dtype=np.float64).reshape(-1, 6)


def _pack(rows: list[tuple]) -> dict[str, np.ndarray]:
    cols = list(zip(*rows, strict=True))
    out = {
        "v": np.array(cols[0], np.float64),
        "w": np.array(cols[1], np.float64),
        "mode": np.array(cols[2], "U16"),
    }
    for k, col in zip(INFO_KEYS, cols[3:], strict=True):
        out[k] = np.array(col, np.float64)
    return out


def _compare(got: dict[str, np.ndarray], ref: dict[str, np.ndarray], what: str) -> None:
    assert len(got["v"]) == len(ref["v"]), f"{what}: {len(got['v'])} cases, golden has {len(ref['v'])}"
    bad = np.flatnonzero(got["mode"] != ref["mode"])
    assert not len(bad), (
        f"{what}: mode differs in cases {bad[:10]}: {got['mode'][bad[:10]]} vs {ref['mode'][bad[:10]]}"
    )
    for k in ("v", "w"):
        err = np.abs(got[k] - ref[k])
        assert err.max(initial=0.0) <= 1e-6, (
            f"{what}: {k} differs by {err.max():.3g} in case {int(err.argmax())}"
        )
    assert np.array_equal(got["n_points"], ref["n_points"]), f"{what}: n_points differ"
    assert np.array_equal(got["segment"], ref["segment"], equal_nan=True), f"{what}: segment differs"
    for k in ("min_clearance_m", "remaining_m", "traj_clearance_m"):
        g, r = got[k], ref[k]
        same_inf = np.isinf(g) == np.isinf(r)
        same_nan = np.isnan(g) == np.isnan(r)
        fin = np.isfinite(g) & np.isfinite(r)
        assert same_inf.all() and same_nan.all(), f"{what}: {k} inf/nan pattern differs"
        assert np.abs(g[fin] - r[fin]).max(initial=0.0) <= 1e-6, f"{what}: {k} differs"


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    if not GOLDEN.exists():
        pytest.fail(f"{GOLDEN} missing; regenerate it from the original code (see this module's docstring)")
    with np.load(GOLDEN) as z:
        return {k: z[k] for k in z.files}


def _split(golden: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix) :]: v for k, v in golden.items() if k.startswith(prefix)}


def test_golden_covers_every_mode(golden) -> None:
    """The scenarios must exercise every decision path, or the comparison proves little."""
    modes = set(golden["single_mode"]) | set(golden["seq_mode"])
    assert {"translate", "rotate", "final", "blocked", "done"} <= modes, modes
    assert (golden["single_mode"] == "blocked").sum() >= 10


def test_single_cases_match_golden(golden) -> None:
    _compare(_pack(run_single(dwa_under_test)), _split(golden, "single_"), "single cases")


@pytest.mark.integration
def test_closed_loop_replay_matches_golden(golden) -> None:
    rec = {"inputs": golden["seq_inputs"][:, 1:], "seq": golden["seq_inputs"][:, 0].astype(int)}
    rows, _ = run_sequences(dwa_under_test, rec)
    _compare(_pack(rows), _split(golden, "seq_"), "closed-loop replay")


def test_frame_cache_follows_content_not_identity() -> None:
    """The per-frame cache must notice a frame mutated in place (same array object)."""
    rng = np.random.default_rng(3)
    pts = _room_frame(rng, 20000, np.array([[0.9, 0.1], [1.5, -0.4]]), (2.5, 1.8))
    xy = np.stack([np.linspace(0, 3, 100), np.zeros(100)], 1)
    ctl = dwa_under_test.DwaController()
    args = ((0.0, 0.0, 0.0), (0.2, 0.0), xy, np.zeros(100))
    ctl.compute(*args, pts)
    pts[:3000] = [0.5, 0.0]  # a wall of points right ahead, written into the same array
    ctl.reset()
    v, w, info = ctl.compute(*args, pts)
    fresh = dwa_under_test.DwaController()
    v2, w2, info2 = fresh.compute(*args, pts.copy())
    assert (v, w, info["mode"], info["n_points"]) == (v2, w2, info2["mode"], info2["n_points"])
    assert info["min_clearance_m"] < 0.25


# ----------------------------------------------------------------------------- regeneration
def _load_reference(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location("dwa_reference", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["dwa_reference"] = mod  # dataclasses resolve the module by name
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--regenerate", action="store_true", required=True)
    ap.add_argument("--reference", required=True, help="path of the ORIGINAL dwa.py (git show 9ddb9c4:...)")
    args = ap.parse_args()
    ref = _load_reference(args.reference)
    single = _pack(run_single(ref))
    rows, inputs = run_sequences(ref)
    seq = _pack(rows)
    out = {f"single_{k}": v for k, v in single.items()}
    out.update({f"seq_{k}": v for k, v in seq.items()})
    out["seq_inputs"] = inputs
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN, **out)
    modes, counts = np.unique(np.concatenate([single["mode"], seq["mode"]]), return_counts=True)
    print(
        f"wrote {GOLDEN}: {len(single['v'])} single cases, {len(seq['v'])} replay steps, modes "
        f"{dict(zip(modes.tolist(), counts.tolist(), strict=True))}"
    )


if __name__ == "__main__":
    main()
