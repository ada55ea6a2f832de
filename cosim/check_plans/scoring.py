"""Scoring ``cosim check-plans``' plans against the driven paths and the expert's plan.

**What is compared.** A plan on ``dock/plan`` is in ``base_link`` at its stamp (the colour frame's
for camera policies, the oracle message's for the expert); the driven path is every odometry (or
ground-truth) pose after that stamp, expressed in the robot frame at the stamp (interpolated
between samples), its stationary tail cut as the dataset's labels are
(:func:`cosim.dataset.generate.trim_trajectory`). The plan, the driven path and the expert's plan are each
resampled with :func:`learning.data.resample_path` to the plan's number of poses after its start
pose: evenly in the combined length ``|dp| + 0.3 m/rad * |dyaw|``, the start excluded, the last
point on the path's end, exactly as dataset labels are made from a driven trajectory. Per frame
and reference: the paper's L2 Dis (mean point distance), the largest point distance, FDPE (final
position error), FDOE (final heading error) and AER (mean heading error), computed by
:func:`learning.metrics.sample_metrics`.

Each plan is the whole docking path from the frame's pose, so the expert's plan from a frame
past its virtual docking point goes back to that point (the live expert re-plans differently
there, :func:`policies.nodes.replan_from`); frames late in the approach therefore differ from the
driven path by design, and the report gives the errors per docking phase as well.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from typing import Any

import numpy as np

from cosim.check_plans.feeding import PlanAttempt
from cosim.check_plans.recording import Scan

#: The references a plan is compared with, in the report's order.
REFERENCES = ("odom", "filtered", "ground_truth", "expert")
REFERENCE_LABELS = {
    "odom": "driven (wheel odometry)",
    "filtered": "driven (EKF)",
    "ground_truth": "driven (ground truth)",
    "expert": "expert (VPG, true dock pose)",
}
#: Per-frame errors: (key, label in the report, unit).
METRICS = (
    ("l2_m", "L2 Dis", "m"),
    ("max_m", "max dist", "m"),
    ("fdpe_m", "FDPE", "m"),
    ("fdoe_deg", "FDOE", "deg"),
    ("aer_deg", "AER", "deg"),
)


def compare_paths(
    plan_xy: np.ndarray, plan_yaw: np.ndarray, ref_xy: np.ndarray, ref_yaw: np.ndarray
) -> dict[str, float]:
    """The errors of one resampled plan against one resampled reference (same length)."""
    from learning.metrics import sample_metrics

    m = sample_metrics(plan_xy, plan_yaw, ref_xy, ref_yaw)
    dist = np.linalg.norm(np.asarray(plan_xy, np.float64) - np.asarray(ref_xy, np.float64), axis=1)
    return {
        "l2_m": m["l2_m"],
        "max_m": float(dist.max()),
        "fdpe_m": m["fdpe_m"],
        "fdoe_deg": m["fdoe_deg"],
        "aer_deg": m["aer_deg"],
        "final_ok": m["final_ok"],
    }


def resampled(poses_xy: np.ndarray, poses_yaw: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
    """A path (first pose its start) as ``q`` poses, the way dataset labels are made."""
    from learning.data import resample_path

    xy, yaw = resample_path(np.asarray(poses_xy, np.float64), np.asarray(poses_yaw, np.float64), q)
    return xy.astype(np.float64), yaw.astype(np.float64)


def expert_plan(
    robot_world: tuple[float, float, float], dock_world: tuple[float, float, float], contact_offset_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The reference expert's plan (the ``expert`` policy's default configuration) from true poses,
    in the robot frame."""
    from policies.expert.vpg import plan_vpg
    from policies.registry import get_policy_spec

    cfg = get_policy_spec("expert").config({}, contact_offset_m=contact_offset_m)
    return plan_vpg(robot_world, dock_world, cfg.contact_offset_m, cfg.vpg_params())


@dataclasses.dataclass
class FrameResult:
    """One checked frame: the report's row and, for plots, the resampled paths."""

    row: dict[str, Any]
    paths: dict[str, tuple[np.ndarray, np.ndarray]] = dataclasses.field(default_factory=dict)


def compare_frame(scan: Scan, attempt: PlanAttempt, contact_offset_m: float) -> tuple[dict, dict]:
    """``(errors per reference, resampled paths)`` of a plan; a reference that cannot be formed is
    None (no ground truth, or the plan's stamp outside it)."""
    q = len(attempt.xy) - 1
    plan_xy, plan_yaw = resampled(attempt.xy, attempt.yaw, q)
    paths = {"plan": (plan_xy, plan_yaw)}
    errors: dict[str, dict | None] = {}
    s = attempt.stamp_s
    tracks = {"odom": scan.odom, "filtered": scan.filtered, "ground_truth": scan.ground_truth}
    for ref, track in tracks.items():
        driven = None if track is None else track.path_after(s)
        if driven is None:
            errors[ref] = None
            continue
        paths[ref] = resampled(driven[:, :2], driven[:, 2], q)
        errors[ref] = compare_paths(plan_xy, plan_yaw, *paths[ref])
    robot = None if scan.ground_truth is None else scan.ground_truth.pose_at(s)
    if robot is None or scan.dock_world is None:
        errors["expert"] = None
    else:
        xy, yaw = expert_plan(robot, scan.dock_world, contact_offset_m)
        paths["expert"] = resampled(xy, yaw, q)
        errors["expert"] = compare_paths(plan_xy, plan_yaw, *paths["expert"])
    return errors, paths


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(v)), "mean": float(v.mean()), "max": float(v.max())}


def reference_stats(rows: list[dict[str, Any]], ref: str) -> dict[str, Any] | None:
    """Median / mean / max of every error over the planned rows that have ``ref`` (callers pass the
    frames the live policy would use, or the others)."""
    have = [r[ref] for r in rows if r["status"] == "planned" and r.get(ref) is not None]
    if not have:
        return None
    out: dict[str, Any] = {"frames": len(have)}
    for key, _, _ in METRICS:
        out[key] = _stats([h[key] for h in have])
    out["final_ok_pct"] = 100.0 * float(np.mean([h["final_ok"] for h in have]))
    return out


def summarise(rows: list[dict[str, Any]], frames_in_recording: int) -> dict[str, Any]:
    """Counts, failure and skip reasons, error statistics per reference and per docking phase."""
    status = Counter(r["status"] for r in rows)
    # The frames the live policy would plan from are what it is judged on; the rest (the dock not
    # in view or off axis, or too close to the end for a re-plan) are reported apart.
    live = [r for r in rows if r["status"] != "planned" or r.get("live", True)]
    other = [r for r in rows if r["status"] == "planned" and not r.get("live", True)]
    phases = list(dict.fromkeys(r["phase"] for r in live if r["status"] == "planned" and r["phase"]))
    by_phase = {}
    for phase in phases:
        sub = [r for r in live if r["phase"] == phase]
        by_phase[str(phase)] = {
            "frames": sum(r["status"] == "planned" for r in sub),
            **{
                ref: {k: v["median"] for k, v in st.items() if isinstance(v, dict)}
                if (st := reference_stats(sub, ref)) is not None
                else None
                for ref in REFERENCES
            },
        }
    return {
        "frames_in_recording": frames_in_recording,
        "frames_selected": len(rows),
        "planned": status["planned"],
        "failed": status["failed"],
        "skipped": status["skipped"],
        "failures": dict(Counter(r["reason"] for r in rows if r["status"] == "failed").most_common()),
        "skips": dict(Counter(r["reason"] for r in rows if r["status"] == "skipped").most_common()),
        "errors": {ref: reference_stats(live, ref) for ref in REFERENCES},
        "not_live": len(other),
        "not_live_reasons": dict(Counter(r["live_skip"] for r in other).most_common()),
        "errors_not_live": {ref: reference_stats(other, ref) for ref in REFERENCES},
        "by_phase": by_phase,
    }
