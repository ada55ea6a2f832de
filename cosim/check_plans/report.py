"""The output of ``cosim check-plans``: ``check_plans.json``, ``check_plans.md`` and two plots.

- ``check_plans.json``: the report of :func:`cosim.check_plans.check.check_plans` (inputs, references,
  what is missing and why, the summary, one row per selected frame).
- ``check_plans.md``: the summary for people: counts, the errors against each reference (median /
  mean / max), medians per docking phase, failure and skip reasons, the plots.
- ``plots/errors.png``: L2 Dis and FDPE (top), FDOE (bottom) of every planned frame over the
  recording's time, one colour per reference; frames without a plan marked at the bottom.
- ``plots/overlay.png``: for a few frames, the plan, the driven paths and the expert's plan in the
  robot frame at the plan's stamp.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from cosim.check_plans.check import CheckResult
from cosim.check_plans.scoring import METRICS, REFERENCE_LABELS, REFERENCES

log = logging.getLogger(__name__)

OUT_JSON = "check_plans.json"
OUT_MD = "check_plans.md"
ERRORS_PLOT = "plots/errors.png"
OVERLAY_PLOT = "plots/overlay.png"
OVERLAY_FRAMES = 4

_COLOURS = {
    "plan": "tab:red",
    "odom": "tab:blue",
    "filtered": "tab:purple",
    "ground_truth": "tab:green",
    "expert": "tab:orange",
}


def write_report(result: CheckResult, out: Path) -> dict[str, Path]:
    """Write the JSON, the Markdown and the plots under ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / OUT_JSON, "md": out / OUT_MD}
    paths["json"].write_text(json.dumps(_jsonable(result.report), indent=1, allow_nan=False) + "\n")
    plots = write_plots(result, out)
    paths.update(plots)
    paths["md"].write_text(markdown(result.report, {k: v.relative_to(out) for k, v in plots.items()}))
    log.info("check-plans: wrote %s, %s and %d plots", paths["json"], paths["md"], len(plots))
    return paths


def _jsonable(obj: Any) -> Any:
    """NaN and infinity as null (strict JSON), numpy scalars as Python numbers."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _cell(stats: dict[str, float] | None, digits: int) -> str:
    if stats is None:
        return "-"
    return " / ".join(f"{stats[k]:.{digits}f}" for k in ("median", "mean", "max"))


def markdown(report: dict[str, Any], plots: dict[str, Path]) -> str:
    """``check_plans.md``."""
    s = report["summary"]
    args = ", ".join(f"{k}={v}" for k, v in report["policy_args"].items()) or "none"
    lines = [
        f"# Plan check: `{report['policy']}` on `{Path(report['recording']).name}`",
        "",
        f"- Recording: `{report['recording']}` ({'simulation' if report['simulation'] else 'robot'}); "
        f"policy `{report['policy']}`, arguments: {args}",
        f"- Colour frames: {s['frames_in_recording']}, every {report['every']}: {s['frames_selected']} "
        f"selected; **{s['planned']} planned**, {s['failed']} without a plan, {s['skipped']} skipped",
        "- Each plan (in `base_link` at its stamp) against the path the robot then drove, in the robot "
        "frame at that stamp, and in simulation against the expert's plan from the true poses; every "
        "path resampled to the plan's poses as dataset labels are (`learning.data.resample_path`).",
        "",
        "## Errors per reference (median / mean / max over the frames the live policy would plan from)",
        "",
        "| reference | frames | "
        + " | ".join(f"{label} ({unit})" for _, label, unit in METRICS)
        + " | final within 5 cm / 5 deg |",
        "|---|---:|" + "---:|" * len(METRICS) + "---:|",
    ]
    for ref in REFERENCES:
        st = s["errors"].get(ref)
        if st is None:
            lines.append(f"| {REFERENCE_LABELS[ref]} | 0 | " + " | ".join("-" for _ in METRICS) + " | - |")
            continue
        cells = [_cell(st[key], 3 if unit == "m" else 2) for key, _, unit in METRICS]
        lines.append(
            f"| {REFERENCE_LABELS[ref]} | {st['frames']} | "
            + " | ".join(cells)
            + f" | {st['final_ok_pct']:.0f} % |"
        )
    if s.get("not_live"):
        reasons = ", ".join(f"{why} {n}" for why, n in s["not_live_reasons"].items())
        lines += [
            "",
            f"## The other {s['not_live']} planned frames (the live policy would not plan from them: "
            f"{reasons})",
            "",
            "| reference | frames | " + " | ".join(f"{label} ({unit})" for _, label, unit in METRICS) + " |",
            "|---|---:|" + "---:|" * len(METRICS),
        ]
        for ref in REFERENCES:
            st = s["errors_not_live"].get(ref)
            if st is not None:
                cells = [_cell(st[key], 3 if unit == "m" else 2) for key, _, unit in METRICS]
                lines.append(f"| {REFERENCE_LABELS[ref]} | {st['frames']} | " + " | ".join(cells) + " |")
    if report["missing"]:
        lines += ["", "Not compared:", ""]
        lines += [f"- {REFERENCE_LABELS[ref]}: {why}" for ref, why in report["missing"].items()]
    if s["by_phase"]:
        lines += [
            "",
            "## Medians per docking phase (the controller's recorded phase at the frame)",
            "",
            "Each plan is a whole docking path from the frame's pose: from a frame past the virtual "
            "docking point the expert's plan goes back to it, which the driven path does not.",
            "",
            "| phase | frames | "
            + " | ".join(f"L2 Dis / FDPE (m), FDOE (deg) vs {REFERENCE_LABELS[r]}" for r in REFERENCES)
            + " |",
            "|---|---:|" + "---|" * len(REFERENCES),
        ]
        for phase, row in s["by_phase"].items():
            cells = []
            for ref in REFERENCES:
                m = row.get(ref)
                cells.append(
                    "-" if m is None else f"{m['l2_m']:.3f} / {m['fdpe_m']:.3f}, {m['fdoe_deg']:.2f}"
                )
            lines.append(f"| {phase} | {row['frames']} | " + " | ".join(cells) + " |")
    for title, counts in (("Frames without a plan", s["failures"]), ("Frames skipped", s["skips"])):
        if counts:
            lines += ["", f"## {title}", "", "| reason | frames |", "|---|---:|"]
            lines += [f"| {reason} | {n} |" for reason, n in counts.items()]
    implausible = [r for r in report["frames"] if r["status"] == "planned" and not r["plan_plausible"]]
    if implausible:
        lines += [
            "",
            f"{len(implausible)} plans are not drivable by a skid-steer base (`learning.metrics`), e.g. "
            f"frame {implausible[0]['frame']}: {implausible[0]['implausible_reason']}",
        ]
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{name}]({path.as_posix()})" for name, path in plots.items()]
    return "\n".join(lines) + "\n"


def write_plots(result: CheckResult, out: Path) -> dict[str, Path]:
    """``plots/errors.png`` and ``plots/overlay.png`` (matplotlib, Agg); nothing without a plan."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result.report["frames"]
    planned = [f for f in result.frames if f.row["status"] == "planned"]
    if not planned:
        return {}
    (out / ERRORS_PLOT).parent.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}

    fig, (ax_p, ax_h) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for ref in REFERENCES:
        have = [r for r in rows if r["status"] == "planned" and r.get(ref) is not None]
        if not have:
            continue
        t = [r["t_s"] for r in have]
        c = _COLOURS[ref]
        ax_p.plot(t, [r[ref]["l2_m"] for r in have], "-", color=c, label=f"L2 Dis vs {REFERENCE_LABELS[ref]}")
        ax_p.plot(
            t, [r[ref]["fdpe_m"] for r in have], "--", color=c, label=f"FDPE vs {REFERENCE_LABELS[ref]}"
        )
        ax_h.plot(
            t, [r[ref]["fdoe_deg"] for r in have], "-", color=c, label=f"FDOE vs {REFERENCE_LABELS[ref]}"
        )
    failed = [r["t_s"] for r in rows if r["status"] == "failed"]
    if failed:
        ax_p.plot(failed, np.zeros(len(failed)), "kx", label="no plan")
    ax_p.set_ylabel("position error (m)")
    ax_h.set_ylabel("heading error (deg)")
    ax_h.set_xlabel("recording time (s)")
    for ax in (ax_p, ax_h):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    ax_p.set_title(f"plans of {result.report['policy']} on {Path(result.report['recording']).name}")
    fig.tight_layout()
    paths["errors"] = out / ERRORS_PLOT
    fig.savefig(paths["errors"], dpi=110)
    plt.close(fig)

    k = min(OVERLAY_FRAMES, len(planned))
    chosen = [planned[i] for i in np.unique(np.linspace(0, len(planned) - 1, k).round().astype(int))]
    fig, axes = plt.subplots(1, len(chosen), figsize=(4.2 * len(chosen), 4.4), squeeze=False)
    for ax, fr in zip(axes[0], chosen, strict=True):
        pts = [np.zeros((1, 2))]
        for name, (xy, yaw) in fr.paths.items():
            label = "plan" if name == "plan" else REFERENCE_LABELS[name]
            style = "o-" if name == "plan" else "-"
            ax.plot(xy[:, 0], xy[:, 1], style, color=_COLOURS[name], ms=2.5, lw=1.2, label=label)
            ax.annotate(
                "",
                xy=(xy[-1, 0] + 0.12 * math.cos(yaw[-1]), xy[-1, 1] + 0.12 * math.sin(yaw[-1])),
                xytext=(xy[-1, 0], xy[-1, 1]),
                arrowprops={"arrowstyle": "->", "color": _COLOURS[name]},
            )  # the final heading
            pts.append(xy)
        ax.plot([0], [0], "ks", ms=5)
        ax.annotate("", xy=(0.15, 0.0), xytext=(0.0, 0.0), arrowprops={"arrowstyle": "->", "color": "k"})
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0) - 0.2, allp.max(axis=0) + 0.2
        centre, half = (lo + hi) / 2, max(hi - lo) / 2
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
        r = fr.row
        ref = next((k for k in ("ground_truth", "filtered", "odom") if r.get(k) is not None), None)
        errs = (
            ""
            if ref is None
            else (f"vs {REFERENCE_LABELS[ref]}: L2 {r[ref]['l2_m']:.3f} m, FDPE {r[ref]['fdpe_m']:.3f} m")
        )
        ax.set_title(
            f"frame {r['frame']} at {r['t_s']:.1f} s ({r['phase'] or 'no phase'})\n{errs}", fontsize=8
        )
        ax.set_xlabel("x (m), base_link at the plan's stamp")
    axes[0][0].set_ylabel("y (m)")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    paths["overlay"] = out / OVERLAY_PLOT
    fig.savefig(paths["overlay"], dpi=110)
    plt.close(fig)
    return paths
