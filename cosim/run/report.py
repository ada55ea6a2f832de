"""The run report: ``report.json`` (schema fixed by docs/architecture.md), ``report.md``, plots, JUnit.

Tools outside the repository read ``report.json``, so its keys are exactly those of
docs/architecture.md, in that order; anything more goes in *additional* keys (``extra``), never
in place of a fixed one. :data:`EPISODE_KEYS` and :data:`REPORT_KEYS` are that schema.

Whether a scenario passes is decided here and only here (:func:`evaluate_pass`), from the
episode results and the scenario's ``pass`` criteria, so ``cosim run``'s exit status,
``report.json``'s ``passed`` and ``cosim suite``'s JUnit verdict always agree.
"""

from __future__ import annotations

import json
import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

EPISODE_KEYS = (
    "index",
    "seed",
    "success",
    "final_position_error_m",
    "final_heading_error_deg",
    "sim_time_s",
    "path_length_m",
    "collisions",
    "failure",
)
REPORT_KEYS = (
    "scenario",
    "policy",
    "seed",
    "mode",
    "episodes",
    "success_rate",
    "passed",
    "wall_time_s",
    "realtime_factor",
)
WALL_CLOCK_KEYS = ("wall_time_s", "realtime_factor")


def _finite_or_none(x: float | None) -> float | None:
    """JSON has no NaN/inf: a metric that could not be measured is written as null."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class EpisodeResult:
    """One episode's outcome, scored from ground truth by the runner.

    ``success`` is the runner's docking verdict (contacts touching, within the thresholds,
    no collision, inside the timeout); ``failure`` is None or a short code such as
    ``timeout``, ``collision``, ``node_died:controller``, ``no_plan``.
    """

    index: int
    seed: int
    success: bool
    final_position_error_m: float | None
    final_heading_error_deg: float | None
    sim_time_s: float
    path_length_m: float
    collisions: int = 0
    failure: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "index": int(self.index),
            "seed": int(self.seed),
            "success": bool(self.success),
            "final_position_error_m": _finite_or_none(self.final_position_error_m),
            "final_heading_error_deg": _finite_or_none(self.final_heading_error_deg),
            "sim_time_s": float(self.sim_time_s),
            "path_length_m": float(self.path_length_m),
            "collisions": int(self.collisions),
            "failure": self.failure,
        }
        _merge_extra(d, self.extra, "episode")
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EpisodeResult:
        missing = [k for k in EPISODE_KEYS if k not in d]
        if missing:
            raise ValueError(f"episode record: missing keys {missing}")
        extra = {k: v for k, v in d.items() if k not in EPISODE_KEYS}
        return cls(**{k: d[k] for k in EPISODE_KEYS}, extra=extra)


def _merge_extra(d: dict[str, Any], extra: Mapping[str, Any], what: str) -> None:
    for k, v in extra.items():
        if k in d:
            raise ValueError(f"{what} extra key {k!r} would replace a fixed report.json key")
        d[k] = v


@dataclass
class RunReport:
    """The whole of ``report.json``. Build it with :meth:`build` so ``passed`` is computed."""

    scenario: str
    policy: str
    seed: int
    mode: str
    episodes: list[EpisodeResult]
    success_rate: float
    passed: bool
    wall_time_s: float
    realtime_factor: float | None
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def build(
        cls,
        *,
        scenario: str,
        policy: str,
        seed: int,
        mode: str,
        episodes: Sequence[EpisodeResult],
        criteria: Any,
        wall_time_s: float,
        realtime_factor: float | None = None,
        extra: Mapping[str, Any] | None = None,
    ) -> RunReport:
        """Scores the episodes against ``criteria`` (a ``PassCriteria`` or mapping).

        ``realtime_factor`` defaults to total sim time / wall time. The reasons for a
        failure go into the additional key ``reasons``.
        """
        eps = list(episodes)
        passed, reasons = evaluate_pass(criteria, eps)
        if realtime_factor is None and wall_time_s > 0:
            realtime_factor = sum(e.sim_time_s for e in eps) / wall_time_s
        more = dict(extra or {})
        more.setdefault("reasons", reasons)
        more.setdefault("criteria", _criteria_dict(criteria))
        return cls(
            scenario=scenario,
            policy=policy,
            seed=seed,
            mode=mode,
            episodes=eps,
            success_rate=success_rate(criteria, eps),
            passed=passed,
            wall_time_s=float(wall_time_s),
            realtime_factor=realtime_factor,
            extra=more,
        )

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "scenario": self.scenario,
            "policy": self.policy,
            "seed": int(self.seed),
            "mode": self.mode,
            "episodes": [e.to_dict() for e in self.episodes],
            "success_rate": float(self.success_rate),
            "passed": bool(self.passed),
            "wall_time_s": float(self.wall_time_s),
            "realtime_factor": _finite_or_none(self.realtime_factor),
        }
        _merge_extra(d, self.extra, "report")
        return d

    def to_json(self) -> str:
        """One line of JSON (what ``--json`` prints last on standard output)."""
        return json.dumps(self.to_dict(), separators=(",", ":"), allow_nan=False, default=_json_default)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunReport:
        missing = [k for k in REPORT_KEYS if k not in d]
        if missing:
            raise ValueError(f"report.json: missing keys {missing}")
        extra = {k: v for k, v in d.items() if k not in REPORT_KEYS}
        fixed = {k: d[k] for k in REPORT_KEYS if k != "episodes"}
        return cls(**fixed, episodes=[EpisodeResult.from_dict(e) for e in d["episodes"]], extra=extra)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"report: cannot write {type(o).__name__} to JSON")


def strip_wall_clock(report: Mapping[str, Any]) -> dict[str, Any]:
    """report.json without its wall-clock fields: equal for two runs of one lockstep seed."""
    return {k: v for k, v in report.items() if k not in WALL_CLOCK_KEYS}


# ---- pass criteria -------------------------------------------------------------------------


_CRITERIA_DEFAULTS = {
    "success_rate_min": 1.0,
    "final_position_error_m": 0.05,
    "final_heading_error_deg": 5.0,
    "timeout_s": 90.0,
}


def _criteria_dict(criteria: Any) -> dict[str, float]:
    return {k: _crit(criteria, k, v) for k, v in _CRITERIA_DEFAULTS.items()}


def _crit(criteria: Any, name: str, default: float) -> float:
    if criteria is None:
        return default
    if isinstance(criteria, Mapping):
        return float(criteria.get(name, default))
    return float(getattr(criteria, name, default))


def episode_failures(criteria: Any, ep: EpisodeResult) -> list[str]:
    """Why an episode does not count as docked under ``criteria`` (empty: it does).

    The runner's ``success`` flag is required, and the thresholds are checked again here,
    so a scenario with stricter thresholds than the world's docking test is honoured.
    """
    pos_max = _crit(criteria, "final_position_error_m", 0.05)
    yaw_max = _crit(criteria, "final_heading_error_deg", 5.0)
    timeout = _crit(criteria, "timeout_s", 90.0)
    out: list[str] = []
    if not ep.success:
        out.append(ep.failure or "not docked")
    pe, he = _finite_or_none(ep.final_position_error_m), _finite_or_none(ep.final_heading_error_deg)
    if pe is None:
        out.append("final position error unknown")
    elif pe >= pos_max:
        out.append(f"final position error {pe:.3f} m >= {pos_max:g} m")
    if he is None:
        out.append("final heading error unknown")
    elif abs(he) >= yaw_max:
        out.append(f"final heading error {abs(he):.2f} deg >= {yaw_max:g} deg")
    if ep.sim_time_s > timeout and "timeout" not in out:
        out.append(f"took {ep.sim_time_s:.1f} s > timeout {timeout:g} s")
    if ep.collisions > 0 and "collision" not in out:
        out.append(f"{ep.collisions} collision(s)")
    return out


def success_rate(criteria: Any, episodes: Sequence[EpisodeResult]) -> float:
    if not episodes:
        return 0.0
    return sum(1 for e in episodes if not episode_failures(criteria, e)) / len(episodes)


def evaluate_pass(criteria: Any, episodes: Sequence[EpisodeResult]) -> tuple[bool, list[str]]:
    """Scenario verdict and its explanation: ``(passed, reasons)``.

    Passes when the fraction of episodes that docked (see :func:`episode_failures`) is at
    least ``success_rate_min``. ``reasons`` names each failed episode and why, and, on a
    fail, the rate against the requirement; it is empty for a clean pass.
    """
    rate_min = _crit(criteria, "success_rate_min", 1.0)
    if not episodes:
        return False, ["no episodes ran"]
    reasons = []
    for ep in episodes:
        why = episode_failures(criteria, ep)
        if why:
            reasons.append(f"episode {ep.index} (seed {ep.seed}): " + "; ".join(why))
    rate = success_rate(criteria, episodes)
    passed = rate >= rate_min - 1e-12
    if not passed:
        reasons.insert(0, f"success rate {rate:.3f} < required {rate_min:g}")
    cut = sum(1 for ep in episodes if ep.failure == "interrupted")
    if cut:  # a run that did not finish never passes, whatever the required rate
        passed = False
        reasons.insert(0, f"interrupted: {cut} of {len(episodes)} episode(s) never ran to the end")
    return passed, reasons


# ---- per-episode traces for the plots --------------------------------------------------------


@dataclass
class EpisodeTrace:
    """What the top-down plot of one episode draws, all in the world frame (x, y in m, yaw rad).

    ``planned`` is one or more planned paths, already transformed from the robot frame at
    planning time into the world frame by the runner. ``obstacles`` are polygons (K x 2),
    ``{"center": (x, y), "radius": r}`` circles or ``{"center", "size", "yaw"}`` boxes.
    ``faults`` are ``(t_s, label)``: a marker is drawn where the robot truly was at t_s.
    """

    index: int
    ground_truth: np.ndarray  # (N, 3) x, y, yaw
    times_s: np.ndarray  # (N,)
    dock_pose: tuple[float, float, float]
    start_pose: tuple[float, float, float] | None = None
    executed: np.ndarray | None = None  # (M, 2+) the robot's wheel odometry drawn from the true start
    planned: list[np.ndarray] = field(default_factory=list)
    obstacles: list[Any] = field(default_factory=list)
    faults: list[tuple[float, str]] = field(default_factory=list)
    room: np.ndarray | None = None  # (K, 2) polygon
    footprint: tuple[float, float] | None = None  # robot (length, width) in m, centred on the pose
    camera: CameraView | None = None  # drawn as the field of view at the start pose
    start_frame: np.ndarray | None = None  # H x W x 3 RGB: the first colour frame of the episode


@dataclass(frozen=True)
class CameraView:
    """Where the colour camera looks from, in the robot frame, and how wide (for the plot's FOV wedge)."""

    x: float
    y: float
    yaw: float
    hfov_rad: float
    range_m: float = 3.0  # how far the wedge is drawn (not a sensor limit)


#: Seconds between the faint footprints along the driven path.
FOOTPRINT_EVERY_S = 3.0


_SCENE_OBSTACLE = {"facecolor": "0.6", "edgecolor": "0.3", "alpha": 0.7}
#: What a fault placed (an obstacle or occluder footprint carries the fault's ``kind``).
_FAULT_OBSTACLE = {"facecolor": "salmon", "edgecolor": "firebrick", "alpha": 0.6, "hatch": "//"}


def _obstacle_patch(ob: Any) -> Any:
    from matplotlib.patches import Circle, Polygon

    style = dict(_FAULT_OBSTACLE if isinstance(ob, Mapping) and "kind" in ob else _SCENE_OBSTACLE)
    if isinstance(ob, Mapping):
        c = np.asarray(ob["center"], dtype=float)[:2]
        if "radius" in ob:
            return Circle(tuple(c), float(ob["radius"]), **style)
        sx, sy = (float(v) for v in np.asarray(ob["size"], dtype=float)[:2])
        yaw = float(ob.get("yaw", 0.0))
        corners = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2.0
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        return Polygon(corners @ rot.T + c, closed=True, **style)
    poly = getattr(ob, "polygon", ob)
    if callable(poly):
        poly = poly()
    pts = np.asarray(poly, dtype=float)
    if pts.ndim != 2 or pts.shape[0] < 3 or pts.shape[1] < 2:
        raise ValueError(f"obstacle: expected a polygon (K>=3 x 2), a circle or a box mapping, got {ob!r}")
    return Polygon(pts[:, :2], closed=True, **style)


def _arrow(ax: Any, pose: Sequence[float], color: str, label: str, length: float = 0.3) -> None:
    x, y, yaw = (float(v) for v in pose[:3])
    ax.annotate(
        "",
        xy=(x + length * math.cos(yaw), y + length * math.sin(yaw)),
        xytext=(x, y),
        arrowprops={"arrowstyle": "->", "color": color, "lw": 2},
    )
    ax.plot([x], [y], "o", color=color, label=label, ms=6)


def _footprint(ax: Any, pose: Sequence[float], size: tuple[float, float], **style: Any) -> None:
    from matplotlib.patches import Polygon

    x, y, yaw = (float(v) for v in pose[:3])
    half_l, half_w = size[0] / 2.0, size[1] / 2.0
    corners = np.array([[-half_l, -half_w], [half_l, -half_w], [half_l, half_w], [-half_l, half_w]])
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    ax.add_patch(Polygon(corners @ rot.T + [x, y], closed=True, **style))


def _camera_wedge(ax: Any, pose: Sequence[float], cam: CameraView) -> None:
    from matplotlib.patches import Polygon

    x, y, yaw = (float(v) for v in pose[:3])
    cx = x + cam.x * math.cos(yaw) - cam.y * math.sin(yaw)
    cy = y + cam.x * math.sin(yaw) + cam.y * math.cos(yaw)
    heading = yaw + cam.yaw
    rays = np.linspace(heading - cam.hfov_rad / 2, heading + cam.hfov_rad / 2, 24)
    arc = np.stack([cx + cam.range_m * np.cos(rays), cy + cam.range_m * np.sin(rays)], 1)
    label = f"camera FOV at start ({math.degrees(cam.hfov_rad):.0f} deg, {cam.range_m:g} m drawn)"
    ax.add_patch(
        Polygon(
            np.vstack([[cx, cy], arc]),
            closed=True,
            facecolor="gold",
            edgecolor="goldenrod",
            alpha=0.25,
            label=label,
        )
    )


def _footprint_times(times: np.ndarray, every_s: float) -> list[int]:
    """Trace indices every ``every_s`` seconds, first and last excluded (they are drawn boldly)."""
    if len(times) < 3:
        return []
    marks = np.arange(times[0] + every_s, times[-1] - every_s / 2, every_s)
    return sorted({int(i) for i in np.searchsorted(times, marks)} - {0, len(times) - 1})


def plot_episode(path: Path, trace: EpisodeTrace, result: EpisodeResult | None = None) -> Path:
    """Top-down plot of one episode: room, obstacles, dock, the robot's footprint at start and end (and
    faintly every few seconds), the camera's field of view at start, plans against the driven path,
    faults; beside it the start colour frame when the trace has one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if trace.start_frame is not None:
        fig, (ax, thumb) = plt.subplots(
            1, 2, figsize=(11.0, 7.0), dpi=100, gridspec_kw={"width_ratios": [3, 2]}
        )
    else:
        fig, ax = plt.subplots(figsize=(6.5, 7.0), dpi=100)
        thumb = None
    try:
        if trace.room is not None and len(trace.room) >= 3:
            room = np.asarray(trace.room, dtype=float)
            ax.fill(room[:, 0], room[:, 1], facecolor="none", edgecolor="k", lw=1.5)
        labelled: set[str] = set()
        for ob in trace.obstacles:
            patch = _obstacle_patch(ob)
            what = "placed by a fault" if isinstance(ob, Mapping) and "kind" in ob else "obstacle"
            if what not in labelled:
                patch.set_label(what)
                labelled.add(what)
            ax.add_patch(patch)
        for i, plan in enumerate(trace.planned):
            p = np.asarray(plan, dtype=float)
            if len(p):
                label = f"planned ({len(trace.planned)} plans)" if i == 0 else None
                ax.plot(p[:, 0], p[:, 1], "--", color="tab:blue", lw=1.2, label=label)
        if trace.executed is not None and len(trace.executed):
            e = np.asarray(trace.executed, dtype=float)
            ax.plot(
                e[:, 0],
                e[:, 1],
                "-",
                color="tab:orange",
                lw=1.2,
                label="wheel odometry (from the true start)",
            )
        gt = np.asarray(trace.ground_truth, dtype=float)
        times = np.asarray(trace.times_s, dtype=float)
        start = trace.start_pose if trace.start_pose is not None else (tuple(gt[0]) if len(gt) else None)
        if trace.camera is not None and start is not None:
            _camera_wedge(ax, start, trace.camera)
        if trace.footprint is not None and len(gt):
            for j, k in enumerate(_footprint_times(times, FOOTPRINT_EVERY_S)):
                label = f"footprint every {FOOTPRINT_EVERY_S:g} s" if j == 0 else None
                _footprint(
                    ax, gt[k], trace.footprint, facecolor="none", edgecolor="0.55", alpha=0.35, label=label
                )
            if start is not None:
                _footprint(
                    ax, start, trace.footprint, facecolor="tab:purple", alpha=0.15, edgecolor="tab:purple"
                )
            _footprint(
                ax,
                gt[-1],
                trace.footprint,
                facecolor="tab:green",
                alpha=0.2,
                edgecolor="darkgreen",
                label="footprint at start / end",
            )
        if len(gt):
            ax.plot(gt[:, 0], gt[:, 1], "-", color="tab:green", lw=2.0, label="driven (ground truth)")
        _arrow(ax, trace.dock_pose, "k", "dock")
        if trace.start_pose is not None:
            _arrow(ax, trace.start_pose, "tab:purple", "start")
        for j, (t, label) in enumerate(trace.faults):
            if not len(gt):
                break
            k = int(np.clip(np.searchsorted(times, t), 0, len(gt) - 1))
            ax.plot([gt[k, 0]], [gt[k, 1]], "X", color="tab:red", ms=10, label="fault" if j == 0 else None)
            ax.annotate(f"{label} @ {t:g}s", (gt[k, 0], gt[k, 1]), textcoords="offset points", xytext=(5, 5))
        title = f"episode {trace.index}"
        if result is not None:
            verdict = "docked" if result.success else f"failed: {result.failure or 'not docked'}"
            title += f" (seed {result.seed}): {verdict}"
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.3)
        # Below the map: the room fills the axes, and a legend inside would hide part of it.
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7, frameon=False)
        if thumb is not None:
            thumb.imshow(np.asarray(trace.start_frame))
            thumb.set_title("camera at start", fontsize=10)
            thumb.axis("off")
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


def plot_summary(path: Path, episodes: Sequence[EpisodeResult], criteria: Any) -> Path:
    """Summary: per-episode verdict, and final errors against the threshold box."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5), dpi=100)
    try:
        idx = [e.index for e in episodes]
        ok = [not episode_failures(criteria, e) for e in episodes]
        ax0.bar(idx, [1] * len(idx), color=["tab:green" if o else "tab:red" for o in ok])
        ax0.set_yticks([])
        if len(idx) <= 30:
            ax0.set_xticks(idx)
        ax0.set_xlabel("episode")
        rate = success_rate(criteria, episodes)
        need = _crit(criteria, "success_rate_min", 1.0)
        ax0.set_title(f"docked {sum(ok)}/{len(ok)} (rate {rate:.2f}, required {need:g})")
        pe = [_finite_or_none(e.final_position_error_m) for e in episodes]
        he = [_finite_or_none(e.final_heading_error_deg) for e in episodes]
        for e, p, h, o in zip(episodes, pe, he, ok, strict=True):
            if p is None or h is None:
                continue
            ax1.plot(p, abs(h), "o", color="tab:green" if o else "tab:red")
            ax1.annotate(str(e.index), (p, abs(h)), textcoords="offset points", xytext=(3, 3), fontsize=7)
        pmax = _crit(criteria, "final_position_error_m", 0.05)
        hmax = _crit(criteria, "final_heading_error_deg", 5.0)
        ax1.axvline(pmax, color="k", ls="--", lw=1)
        ax1.axhline(hmax, color="k", ls="--", lw=1)
        ax1.set_xlabel("final position error [m]")
        ax1.set_ylabel("|final heading error| [deg]")
        ax1.set_title("final errors (dashed: thresholds)")
        ax1.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


# ---- writing the run folder ---------------------------------------------------------------


def _fmt(x: float | None, spec: str) -> str:
    x = _finite_or_none(x)
    return "–" if x is None else format(x, spec)


def render_markdown(
    report: RunReport,
    criteria: Any,
    plots: Iterable[str] = (),
    episode_plots: Mapping[int, str] | None = None,
) -> str:
    """report.md: verdict, summary figures, per-episode table (each row links its episode's plot
    from ``episode_plots``, index -> relative path), failure reasons, plots."""
    episode_plots = dict(episode_plots or {})
    eps = report.episodes
    passed, reasons = evaluate_pass(criteria, eps)
    c = _criteria_dict(criteria)
    lines = [
        f"# Scenario `{report.scenario}`: {'PASSED' if passed else 'FAILED'}",
        "",
        f"- policy `{report.policy}`, mode `{report.mode}`, base `{report.extra.get('base', 'direct')}`, "
        f"seed {report.seed}, {len(eps)} episode(s)",
        f"- success rate **{report.success_rate:.3f}** (required {c['success_rate_min']:g});"
        f" thresholds {c['final_position_error_m']:g} m, {c['final_heading_error_deg']:g} deg,"
        f" timeout {c['timeout_s']:g} s",
        f"- wall time {report.wall_time_s:.1f} s, realtime factor {_fmt(report.realtime_factor, '.2f')}",
    ]
    if report.extra.get("interrupted"):
        done = sum(1 for e in eps if e.failure != "interrupted")
        lines.insert(1, "")
        lines.insert(
            2,
            f"**Interrupted** (Ctrl-C) after {done} of {len(eps)} episode(s): the rest are marked "
            "`interrupted`, and the verdict counts them as failed.",
        )
    pe = np.array(
        [e.final_position_error_m for e in eps if _finite_or_none(e.final_position_error_m) is not None]
    )
    he = np.array(
        [
            abs(e.final_heading_error_deg)
            for e in eps
            if _finite_or_none(e.final_heading_error_deg) is not None
        ]
    )
    if len(pe):
        lines.append(
            f"- final position error: mean {pe.mean():.3f}, median {np.median(pe):.3f}, max {pe.max():.3f} m"
        )
    if len(he):
        lines.append(
            f"- final heading error: mean {he.mean():.2f}, median {np.median(he):.2f}, max {he.max():.2f} deg"
        )
    lines += [
        "",
        "| episode | seed | docked | final pos. err. [m] | final head. err. [deg] | sim time [s] "
        "| path [m] | collisions | failure | plot |",
        "|---:|---:|:---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for e in eps:
        ok = not episode_failures(criteria, e)
        plot = f"[top-down]({episode_plots[e.index]})" if e.index in episode_plots else ""
        lines.append(
            f"| {e.index} | {e.seed} | {'yes' if ok else 'no'} | {_fmt(e.final_position_error_m, '.3f')} "
            f"| {_fmt(e.final_heading_error_deg, '.2f')} | {e.sim_time_s:.1f} | {e.path_length_m:.2f} "
            f"| {e.collisions} | {e.failure or ''} | {plot} |"
        )
    lines += ["", "## Failure reasons", ""]
    lines += [f"- {r}" for r in reasons] if reasons else ["none"]
    plots = list(plots)
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{Path(p).stem}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


def write_report(
    run_dir: str | Path,
    report: RunReport,
    episodes_detail: Sequence[EpisodeTrace] = (),
    criteria: Any = None,
) -> dict[str, Path]:
    """Writes report.json, report.md, ``plots/episode_NNN.png`` per trace and ``plots/summary.png``.

    ``criteria`` (the scenario's ``pass``) is needed for report.md and the summary plot;
    when None it is taken from ``report.extra["criteria"]`` or the seed paper's defaults.
    Returns the written paths by name.
    """
    run = Path(run_dir)
    plots_dir = run / "plots"
    plots_dir.mkdir(parents=True, exist_ok=True)
    if criteria is None:
        criteria = report.extra.get("criteria")
    written: dict[str, Path] = {}
    by_index = {e.index: e for e in report.episodes}
    rel_plots = []
    episode_plots: dict[int, str] = {}
    for trace in episodes_detail:
        p = plot_episode(plots_dir / f"episode_{trace.index:03d}.png", trace, by_index.get(trace.index))
        written[f"episode_{trace.index:03d}"] = p
        rel_plots.append(str(p.relative_to(run)))
        episode_plots[trace.index] = rel_plots[-1]
    if report.episodes:
        written["summary"] = plot_summary(plots_dir / "summary.png", report.episodes, criteria)
        rel_plots.insert(0, str(written["summary"].relative_to(run)))
    json_path = run / "report.json"
    json_path.write_text(
        json.dumps(report.to_dict(), indent=2, allow_nan=False, default=_json_default) + "\n",
        encoding="utf-8",
    )
    written["report.json"] = json_path
    md_path = run / "report.md"
    md_path.write_text(render_markdown(report, criteria, rel_plots, episode_plots), encoding="utf-8")
    written["report.md"] = md_path
    log.info("report written to %s (%s)", run, "passed" if report.passed else "failed")
    return written


# ---- JUnit for `cosim suite` ---------------------------------------------------------------


@dataclass
class SuiteCase:
    """One scenario of a suite. ``error`` set: the scenario could not run (bad input)."""

    name: str
    passed: bool
    time_s: float = 0.0
    reasons: list[str] = field(default_factory=list)
    error: str | None = None
    file: str | None = None

    @classmethod
    def from_report(cls, report: RunReport, file: str | None = None) -> SuiteCase:
        return cls(
            name=report.scenario,
            passed=report.passed,
            time_s=report.wall_time_s,
            reasons=list(report.extra.get("reasons", [])),
            file=file,
        )


def write_junit(
    path: str | Path, results: Sequence[SuiteCase | RunReport], suite_name: str = "cosim"
) -> Path:
    """JUnit XML: one ``<testcase>`` per scenario; failed criteria -> ``<failure>``, a
    scenario that could not run -> ``<error>``. CI systems read this to show verdicts."""
    cases = [r if isinstance(r, SuiteCase) else SuiteCase.from_report(r) for r in results]
    failures = sum(1 for c in cases if c.error is None and not c.passed)
    errors = sum(1 for c in cases if c.error is not None)
    total_time = sum(c.time_s for c in cases)
    root = ET.Element("testsuites", name=suite_name, tests=str(len(cases)))
    root.set("failures", str(failures))
    root.set("errors", str(errors))
    root.set("time", f"{total_time:.3f}")
    suite = ET.SubElement(
        root,
        "testsuite",
        name=suite_name,
        tests=str(len(cases)),
        failures=str(failures),
        errors=str(errors),
        skipped="0",
        time=f"{total_time:.3f}",
    )
    for c in cases:
        tc = ET.SubElement(
            suite, "testcase", classname=f"{suite_name}.scenarios", name=c.name, time=f"{c.time_s:.3f}"
        )
        if c.file:
            tc.set("file", c.file)
        if c.error is not None:
            el = ET.SubElement(
                tc, "error", message=c.error.splitlines()[0] if c.error else "error", type="error"
            )
            el.text = c.error
        elif not c.passed:
            msg = c.reasons[0] if c.reasons else "pass criteria not met"
            el = ET.SubElement(tc, "failure", message=msg, type="criteria")
            el.text = "\n".join(c.reasons) or msg
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)
    return out
