"""``cosim dataset compare-experts``: the privileged expert against the full-sensor one, same plans.

Both experts plan with VPG on the true dock pose; they differ in what the controller is fed
(:mod:`cosim.dataset.privileged_expert`): ground-truth pose and scene outlines, or wheel odometry +
IMU through the EKF and the simulated MID-360 cloud. Every attempt plan (scene, scene seed, clutter, camera
imperfections, start pose) is run once with each, and the labels are compared where both docked:
the distance between corresponding points of the 32-point paths (mean and max per sample) and
the heading difference. Also per expert: success, failure reasons, CPU and wall time per
attempt. The privileged expert is the dataset's default when the mean label difference stays
under :data:`LABEL_GOAL_M` (``docs/dataset_format.md``).
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from bridge.geometry import wrap_angle_lo

log = logging.getLogger(__name__)

LABEL_GOAL_M = 0.02


def run_plan(args: tuple[int, int, str, dict[str, Any]]) -> dict[str, Any]:
    """One attempt plan (sample ``sid``, attempt 0) with one expert: outcome, label, times."""
    from bridge.malloc import tune_malloc
    from cosim.dataset.generate import GenSettings, plan_attempt, run_attempt
    from cosim.scenario import SCENES

    tune_malloc()
    seed, sid, expert, settings = args
    s = GenSettings.from_kwargs({**settings, "expert": expert, "require_success": False})
    plan = plan_attempt(seed, sid, 0, list(SCENES), s)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    sample, failure = run_attempt(plan, s, seed)
    row: dict[str, Any] = {
        "id": sid,
        "expert": expert,
        "scene": plan.scene,
        "cpu_s": time.process_time() - cpu0,
        "wall_s": time.perf_counter() - wall0,
    }
    if sample is None:
        return {**row, "success": False, "failure": failure}
    return {
        **row,
        "success": bool(sample.meta["success"]),
        "failure": sample.meta["failure"],
        "sim_s": sample.meta["episode_sim_time_s"],
        "final_position_error_m": sample.meta["final_position_error_m"],
        "final_heading_error_deg": sample.meta["final_heading_error_deg"],
        "path_xy": sample.path_xy.tolist(),
        "path_yaw": sample.path_yaw.tolist(),
    }


def label_difference(a: dict[str, Any], b: dict[str, Any]) -> dict[str, float]:
    """Point-wise difference of two rows' Q-point paths: mean / max distance, mean / max heading."""
    pa, pb = np.asarray(a["path_xy"]), np.asarray(b["path_xy"])
    d = np.linalg.norm(pa - pb, axis=1)
    dyaw = np.abs(wrap_angle_lo(np.asarray(a["path_yaw"]) - np.asarray(b["path_yaw"])))
    return {
        "mean_m": float(d.mean()),
        "max_m": float(d.max()),
        "final_m": float(d[-1]),
        "mean_heading_deg": float(np.degrees(dyaw.mean())),
        "max_heading_deg": float(np.degrees(dyaw.max())),
    }


def _stats(v: list[float]) -> dict[str, float] | None:
    if not v:
        return None
    a = np.asarray(v, dtype=np.float64)
    return {
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def summarise(
    rows: list[dict[str, Any]], experts: tuple[str, str] = ("privileged", "sensors")
) -> dict[str, Any]:
    """Per-expert outcome and cost, and the label differences over the plans both docked."""
    by = {e: {r["id"]: r for r in rows if r["expert"] == e} for e in experts}
    ids = sorted(set(by[experts[0]]) & set(by[experts[1]]))
    per_expert = {}
    for e in experts:
        rs = [by[e][i] for i in ids]
        ok = [r for r in rs if r["success"]]
        per_expert[e] = {
            "attempts": len(rs),
            "docked": len(ok),
            "success_rate": len(ok) / len(rs) if rs else None,
            "failures": dict(sorted(Counter(str(r["failure"]) for r in rs if not r["success"]).items())),
            "cpu_s_per_attempt": _stats([r["cpu_s"] for r in rs]),
            "wall_s_per_attempt": _stats([r["wall_s"] for r in rs]),
            "cpu_s_per_docked_sample": sum(r["cpu_s"] for r in rs) / len(ok) if ok else None,
            "sim_s_per_attempt": _stats([r["sim_s"] for r in rs if "sim_s" in r]),
            "final_position_error_m": _stats([r["final_position_error_m"] for r in ok]),
            "final_heading_error_deg": _stats([r["final_heading_error_deg"] for r in ok]),
        }
    both = [i for i in ids if by[experts[0]][i]["success"] and by[experts[1]][i]["success"]]
    diffs = [label_difference(by[experts[0]][i], by[experts[1]][i]) for i in both]
    disagree = [
        {"id": i, **{e: by[e][i]["failure"] for e in experts}}
        for i in ids
        if by[experts[0]][i]["success"] != by[experts[1]][i]["success"]
    ]
    label = {k: _stats([d[k] for d in diffs]) for k in (diffs[0] if diffs else {})}
    mean_m = label["mean_m"]["mean"] if diffs else None
    a, b = (
        per_expert[experts[0]]["cpu_s_per_docked_sample"],
        per_expert[experts[1]]["cpu_s_per_docked_sample"],
    )
    return {
        "plans": len(ids),
        "both_docked": len(both),
        "outcome_differs": disagree,
        "experts": per_expert,
        "label_difference": label,
        "label_goal_m": LABEL_GOAL_M,
        "mean_label_difference_m": mean_m,
        "privileged_meets_label_goal": mean_m is not None and mean_m < LABEL_GOAL_M,
        "cpu_ratio_privileged_over_sensors": a / b if a and b else None,
        "worst": sorted(
            ({"id": i, **d} for i, d in zip(both, diffs, strict=True)), key=lambda r: -r["mean_m"]
        )[:5],
    }


def compare_experts(
    plans: int,
    seed: int = 0,
    workers: int = 2,
    out: Path | None = None,
    progress: bool = True,
    **settings: Any,
) -> dict[str, Any]:
    """Run sample ids ``0 .. plans-1`` (attempt 0) with both experts; return (and write) the summary."""
    if plans < 1 or workers < 1:
        raise ValueError(f"compare-experts: --plans and --workers must be >= 1, got {plans}, {workers}")
    from cosim.dataset.generate import GenSettings

    GenSettings.from_kwargs(settings)  # bad settings fail here, before any worker starts
    tasks = [(seed, i, e, settings) for i in range(plans) for e in ("privileged", "sensors")]
    rows: list[dict[str, Any]] = []
    os.environ.setdefault("MUJOCO_GL", "egl")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="episode", desc="compare-experts", dynamic_ncols=True)
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(workers, maxtasksperchild=50) as pool:
        for row in pool.imap_unordered(run_plan, tasks):
            rows.append(row)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    summary = {"seed": seed, "settings": settings, "workers": workers, "wall_s": time.perf_counter() - t0}
    summary.update(summarise(rows))
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare_experts.json").write_text(json.dumps(summary, indent=2))
        with open(out / "compare_experts_rows.jsonl", "w") as f:
            for r in sorted(rows, key=lambda r: (r["id"], r["expert"])):
                f.write(json.dumps(r) + "\n")
    return summary
