"""The check of ``cosim check-plans``: frames chosen, planned, scored and summed up.

Every ``every``-th colour frame of the recording (:mod:`cosim.check_plans.recording`) goes through
the policy's own node (:mod:`cosim.check_plans.feeding`), and each plan is compared with
(:mod:`cosim.check_plans.scoring`)

- ``odom``: the path the robot then drove by its wheel odometry (``scout/odom``),
- ``filtered``: the same by the controller's EKF (wheel odometry and gyro,
  ``scout/odometry/filtered``), the estimate the controller tracks the plan with,
- ``ground_truth``: the same from the simulator's true pose (``sim/ground_truth``), where the
  recording has it,
- ``expert``: the plan of Virtual Point Guidance (:func:`policies.expert.vpg.plan_vpg`, the
  expert's default configuration) from the true robot and dock poses, where they are known.

Frames the check does not plan: after the robot's last motion (nothing was driven after them) and
before the first odometry message. Bad input (:class:`CheckPlansError`, exit 2): a missing,
truncated or damaged file, no colour frames, no odometry, a topic the policy's node needs missing
from the recording, an unknown policy or arguments it refuses.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
from pathlib import Path
from typing import Any

from bridge import messages as msgs
from bridge.record import normalize_topic
from cosim.check_plans.feeding import (
    NodeFeeder,
    PlanAttempt,
    build_policy_node,
    check_inputs,
    contact_offset,
    frames_with_images,
    input_topics,
    pair_images,
)
from cosim.check_plans.recording import (
    FILTERED_TOPIC,
    GROUND_TRUTH_TOPIC,
    ODOM_TOPIC,
    CheckPlansError,
    Scan,
    scan_recording,
)
from cosim.check_plans.scoring import FrameResult, compare_frame, summarise

log = logging.getLogger(__name__)


@dataclasses.dataclass
class CheckResult:
    """The report (``report``: what ``check_plans.json`` holds) and the frames' paths."""

    report: dict[str, Any]
    frames: list[FrameResult]


def check_plans(
    recording: str | Path,
    policy: str,
    policy_args: dict[str, Any] | None = None,
    *,
    every: int = 1,
    namespace: str = "scout",
    progress: bool = False,
) -> CheckResult:
    """Run ``policy`` on every ``every``-th colour frame of ``recording`` and compare its plans
    (see the module docstring); :class:`CheckPlansError` on bad input."""
    from bridge.transport import resolve_key
    from policies.registry import get_policy_spec

    path = Path(recording)
    policy_args = dict(policy_args or {})
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise CheckPlansError(f"--every: expected a whole number >= 1, got {every!r}")
    try:
        get_policy_spec(policy)
    except KeyError as err:
        raise CheckPlansError(str(err.args[0])) from None

    log.info("check-plans: reading %s", path)
    scan = scan_recording(path, namespace)
    offset = contact_offset(scan.simulation)
    node = build_policy_node(policy, policy_args, offset)
    check_inputs(scan, node, namespace, policy)
    odom_topic = normalize_topic(resolve_key(ODOM_TOPIC, namespace))

    pending = _select_frames(scan, every, odom_topic)
    selected = [stamp for _, stamp, skip in pending if skip is None]
    log.info(
        "check-plans: %d colour frames, every %d: %d to plan with %s, %d skipped (after the robot's "
        "last motion or before odometry)",
        len(scan.colour_stamps),
        every,
        len(selected),
        policy,
        len(pending) - len(selected),
    )
    if not selected:
        raise CheckPlansError(
            f"{path}: no colour frame to check: none lies between the first message on {odom_topic} "
            "and the robot's last motion"
        )
    results = _plan_frames(scan, node, namespace, selected, offset, progress)
    frames = []
    for k, stamp, skip in pending:
        fr = FrameResult(_row(scan, stamp, "skipped", skip)) if skip is not None else results[stamp]
        fr.row["frame"] = k
        frames.append(fr)
    report = {
        "recording": str(path),
        "policy": policy,
        "policy_args": policy_args,
        "namespace": namespace,
        "every": every,
        "simulation": scan.simulation,
        "contact_offset_m": offset,
        **_references(scan, namespace, odom_topic),
        "summary": summarise([f.row for f in frames], len(scan.colour_stamps)),
        "frames": [f.row for f in frames],
    }
    s = report["summary"]
    log.info("check-plans: %d planned, %d failed, %d skipped", s["planned"], s["failed"], s["skipped"])
    return CheckResult(report, frames)


def _select_frames(scan: Scan, every: int, odom_topic: str) -> list[tuple[int, int, str | None]]:
    """(frame index, stamp ns, why not planned or None) of every ``every``-th colour frame."""
    t_end = scan.odom.motion_end()
    t_first = float(scan.odom.t[0])
    colour = scan.colour_stamps
    pending: list[tuple[int, int, str | None]] = []
    for k in range(0, len(colour), every):
        t = colour[k] / 1e9
        skip = None
        if t < t_first - 1e-9:
            skip = f"before the first message on {odom_topic}"
        elif t >= t_end - 1e-9:
            skip = "the robot did not move after this frame"
        pending.append((k, colour[k], skip))
    return pending


def _plan_frames(
    scan: Scan, node: Any, namespace: str, selected: list[int], offset: float, progress: bool
) -> dict[int, FrameResult]:
    """Feed the node each selected frame (with its paired images) and score its plan."""
    topics = input_topics(node, namespace)
    image_inputs = {i.name: topics[i.name] for i in node.inputs if i.msgtype == msgs.IMAGE}
    pairing = pair_images(scan, selected, node, namespace)
    feeder = NodeFeeder(node, scan, namespace)
    results: dict[int, FrameResult] = {}
    bar = _progress_bar(len(selected), progress)
    try:
        planner = getattr(node, "planner", None)
        min_remaining = planner.live_min_remaining_m() if planner is not None else 0.0
        first_live: int | None = None
        for stamp, images in frames_with_images(scan, pairing, image_inputs):
            attempt = feeder.plan(stamp, images)
            fr = _frame_result(scan, stamp, attempt, offset)
            if fr.row["status"] == "planned":
                why = attempt.live_skip or _too_close(scan, stamp, min_remaining, first_live is None)
                fr.row["live"], fr.row["live_skip"] = why is None, why
                if why is None and first_live is None:
                    first_live = stamp
            fr.row["image_offsets_s"] = {
                n: (t - stamp) / 1e9 for n, t in pairing[stamp].items() if t != stamp
            }
            results[stamp] = fr
            bar.update(1)
            if not progress and (
                len(results) % max(1, len(selected) // 10) == 0 or len(results) == len(selected)
            ):
                log.info("check-plans: %d / %d frames done", len(results), len(selected))
    finally:
        bar.close()
        feeder.close()
    return results


def _too_close(scan: Scan, stamp: int, min_remaining_m: float, first: bool) -> str | None:
    """The live policy re-plans only while its plan ends farther than ``min_remaining_m``; its
    first plan is made wherever the request finds it. The plan's end is where the robot stopped."""
    if first or min_remaining_m <= 0:
        return None
    here, end = scan.odom.pose_at(stamp / 1e9), scan.odom.pose_at(scan.odom.motion_end())
    if here is None or end is None:
        return None
    left = math.hypot(end[0] - here[0], end[1] - here[1])
    if left > min_remaining_m:
        return None
    return f"within {min_remaining_m:g} m of the end (driven on odometry, never re-planned live)"


def _references(scan: Scan, namespace: str, odom_topic: str) -> dict[str, Any]:
    """The report's ``references`` (topic of each) and ``missing`` (why a reference is absent)."""
    from bridge.transport import resolve_key

    truth = scan.ground_truth is not None
    filtered_topic = normalize_topic(resolve_key(FILTERED_TOPIC, namespace))
    missing = {}
    if scan.filtered is None:
        missing["filtered"] = (
            f"no {filtered_topic} in the recording (the controller's EKF did not run or was not recorded)"
        )
    if not truth:
        missing["ground_truth"] = (
            f"no {GROUND_TRUTH_TOPIC} in the recording (a robot recording has none): the driven path "
            "comes from wheel odometry alone"
        )
        missing["expert"] = (
            "the expert's plan needs the true robot and dock poses, which only a simulation recording holds"
        )
    references = {
        "odom": odom_topic,
        "filtered": filtered_topic if scan.filtered else None,
        "ground_truth": GROUND_TRUTH_TOPIC if truth else None,
        "expert": f"VPG from the true robot and dock poses of {GROUND_TRUTH_TOPIC}" if truth else None,
    }
    return {"references": references, "missing": missing}


def _row(scan: Scan, stamp: int, status: str, reason: str | None) -> dict[str, Any]:
    t = stamp / 1e9
    return {
        "frame": None,
        "stamp_s": t,
        "t_s": t - scan.t0,
        "phase": scan.phase_at(t),
        "status": status,
        "reason": reason,
    }


def _frame_result(scan: Scan, stamp: int, attempt: PlanAttempt, offset: float) -> FrameResult:
    if attempt.xy is None or len(attempt.xy) < 2:
        reason = attempt.failure or "the plan has a single pose"
        row = _row(scan, stamp, "failed", reason)
        row["missing_inputs"] = attempt.missing
        return FrameResult(row)
    if scan.odom.pose_at(attempt.stamp_s) is None:
        row = _row(scan, stamp, "failed", "the plan's stamp lies outside the recorded odometry")
        row["plan_stamp_s"] = attempt.stamp_s
        return FrameResult(row)
    from learning.metrics import plausibility_violation

    errors, paths = compare_frame(scan, attempt, offset)
    plan_xy, plan_yaw = paths["plan"]
    why = plausibility_violation(plan_xy, plan_yaw)
    row = _row(scan, stamp, "planned", None)
    row.update(
        plan_stamp_s=attempt.stamp_s,
        plan_poses=len(attempt.xy),
        points=len(plan_xy),
        plan_plausible=why is None,
        implausible_reason=why,
        missing_inputs=attempt.missing,
        **errors,
    )
    return FrameResult(row, paths)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="check-plans", file=sys.stderr, dynamic_ncols=True)
