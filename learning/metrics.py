"""The paper's offline metrics (DVDP, section IV-C): L2 Dis, AER, FDPE, FDOE and SR.

Definitions used here (the paper gives them in words only):

- **L2 Dis** (m): mean over the Q path points of the Euclidean distance between predicted and
  ground-truth positions; averaged over samples.
- **AER** (deg): mean over the Q points of the absolute wrapped heading difference.
- **FDPE** (m) / **FDOE** (deg): the same two errors at the last point (the docked pose).
- **SR** (%): share of samples with FDPE < 0.05 m, FDOE < 5 deg, a collision-free path and a
  kinematically plausible path, both checked on the *predicted* path with the start pose
  (the origin of the start frame) prepended.

Collision rule: the SCOUT Mini footprint rectangle (0.612 m long, 0.580 m wide, AgileX data
sheet, centred on ``base_link``) is swept along the path: consecutive poses are interpolated
(linear in x, y and in the shortest heading difference) so that no sub-step exceeds half a map
cell or 5 degrees, and a pose collides when the centre of an occupied cell of the sample's
obstacle map lies inside the rectangle shrunk by ``margin_m`` (default 1 cm: docking ends
with the bumper touching the dock, and the dock's contacts are sprung). With the cell-centre
test, a pose may overlap an obstacle by up to ``margin_m`` + half a cell before it counts.

Plausibility rule for a skid-steer base: it can rotate in place and drive forward/backward
along its heading, but it cannot move sideways. Curvature is therefore *not* bounded (turning
in place is infinite curvature); what is bounded is the direction of motion relative to the
heading. For each step between consecutive poses:

1. no jump: translation <= ``max_step_m`` (0.5 m; a Q=32 path of a 6 m docking run has
   ~0.2 m steps),
2. bounded turn per step: |heading change| <= ``max_turn_step_deg`` (90 deg; larger turns
   between two samples make rule 3 ambiguous),
3. no sideways motion: when the step translates more than ``min_move_m`` (2 cm), the chord
   direction must lie between the step's start and end heading (any mix of in-place rotation
   and straight driving with a monotone heading gives exactly that), widened by
   ``max_slip_deg`` (15 deg of skid slip / tracking noise); reversing is allowed (the chord
   is then compared with heading + 180 deg) unless ``allow_reverse`` is False.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence

import numpy as np

from bridge.geometry import wrap_angle

FOOTPRINT_LENGTH_M = 0.612  # AgileX SCOUT Mini data sheet: 612 x 580 x 245 mm
FOOTPRINT_WIDTH_M = 0.580
FDPE_THRESHOLD_M = 0.05
FDOE_THRESHOLD_DEG = 5.0


def yaw_from_cs(cs: np.ndarray) -> np.ndarray:
    """Heading from (cos, sin) pairs (..., 2); need not be unit norm."""
    cs = np.asarray(cs, dtype=np.float64)
    return np.arctan2(cs[..., 1], cs[..., 0])


def _with_start(
    xy: np.ndarray, yaw: np.ndarray, start: Sequence[float] | None
) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    if len(yaw) != len(xy):
        raise ValueError(f"path has {len(xy)} positions but {len(yaw)} headings")
    if start is not None:
        xy = np.concatenate([np.asarray(start[:2], dtype=np.float64)[None], xy])
        yaw = np.concatenate([[float(start[2])], yaw])
    return xy, yaw


def densify(
    xy: np.ndarray, yaw: np.ndarray, max_step_m: float, max_turn_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Insert interpolated poses so that no step exceeds ``max_step_m`` or ``max_turn_rad``."""
    if len(xy) < 2:
        return xy, yaw
    dp = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    dyaw = wrap_angle(np.diff(yaw))
    n = np.maximum(1, np.ceil(np.maximum(dp / max_step_m, np.abs(dyaw) / max_turn_rad))).astype(int)
    seg = np.repeat(np.arange(len(n)), n)
    frac = np.concatenate([np.arange(k) / k for k in n])
    out_xy = xy[seg] + (xy[seg + 1] - xy[seg]) * frac[:, None]
    out_yaw = yaw[seg] + dyaw[seg] * frac
    return np.concatenate([out_xy, xy[-1:]]), np.concatenate([out_yaw, yaw[-1:]])


def first_collision(
    xy: np.ndarray,
    yaw: np.ndarray,
    obstacle_map: np.ndarray,
    resolution_m: float,
    origin_xy: Sequence[float],
    footprint: tuple[float, float] = (FOOTPRINT_LENGTH_M, FOOTPRINT_WIDTH_M),
    margin_m: float = 0.01,
    start: Sequence[float] | None = (0.0, 0.0, 0.0),
) -> tuple[float, float] | None:
    """World (start-frame) position of the first occupied cell the swept footprint hits, or None.

    ``obstacle_map`` rows are y and columns x; cell (r, c) has its centre at
    ``origin + ((c + 0.5) * res, (r + 0.5) * res)``. A negative ``margin_m`` inflates the
    footprint (used to demand clearance).
    """
    grid = np.asarray(obstacle_map)
    if grid.ndim != 2:
        raise ValueError(f"obstacle_map must be 2-D, got shape {grid.shape}")
    if resolution_m <= 0:
        raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
    pxy, pyaw = _with_start(xy, yaw, start)
    if not (np.all(np.isfinite(pxy)) and np.all(np.isfinite(pyaw))):
        raise ValueError("path contains NaN or infinity")
    rows, cols = np.nonzero(grid)
    if len(rows) == 0:
        return None
    cells = np.asarray(origin_xy, dtype=np.float64)[None] + (np.stack([cols, rows], 1) + 0.5) * resolution_m
    hl, hw = footprint[0] / 2 - margin_m, footprint[1] / 2 - margin_m
    if hl <= 0 or hw <= 0:
        raise ValueError(f"margin_m {margin_m} leaves no footprint of {footprint}")
    reach = math.hypot(hl, hw)
    lo, hi = pxy.min(axis=0) - reach, pxy.max(axis=0) + reach
    near = np.all((cells >= lo) & (cells <= hi), axis=1)
    cells = cells[near]
    if len(cells) == 0:
        return None
    dxy, dyaw = densify(pxy, pyaw, resolution_m / 2, math.radians(5.0))
    c, s = np.cos(dyaw)[:, None], np.sin(dyaw)[:, None]
    rel_x = cells[None, :, 0] - dxy[:, None, 0]
    rel_y = cells[None, :, 1] - dxy[:, None, 1]
    lx = c * rel_x + s * rel_y
    ly = -s * rel_x + c * rel_y
    inside = (np.abs(lx) < hl) & (np.abs(ly) < hw)
    hit = np.argwhere(inside)
    if len(hit) == 0:
        return None
    k = hit[0, 1]
    return float(cells[k, 0]), float(cells[k, 1])


def path_collision_free(*args, **kwargs) -> bool:
    """True when :func:`first_collision` finds nothing (same arguments)."""
    return first_collision(*args, **kwargs) is None


@dataclasses.dataclass(frozen=True)
class Plausibility:
    """Skid-steer plausibility limits (see the module docstring for why these rules)."""

    max_step_m: float = 0.5
    max_turn_step_deg: float = 90.0
    min_move_m: float = 0.02
    max_slip_deg: float = 15.0
    allow_reverse: bool = True


def plausibility_violation(
    xy: np.ndarray,
    yaw: np.ndarray,
    limits: Plausibility = Plausibility(),
    start: Sequence[float] | None = (0.0, 0.0, 0.0),
) -> str | None:
    """None when the path is kinematically plausible for a skid-steer base, else the reason."""
    pxy, pyaw = _with_start(xy, yaw, start)
    if not (np.all(np.isfinite(pxy)) and np.all(np.isfinite(pyaw))):
        return "path contains NaN or infinity"
    d = np.diff(pxy, axis=0)
    dp = np.linalg.norm(d, axis=1)
    dyaw = wrap_angle(np.diff(pyaw))
    for k in range(len(dp)):
        if dp[k] > limits.max_step_m:
            return f"jump at step {k}: {dp[k]:.3f} m > {limits.max_step_m} m"
        if abs(dyaw[k]) > math.radians(limits.max_turn_step_deg):
            return f"turn at step {k}: {math.degrees(abs(dyaw[k])):.1f} deg > {limits.max_turn_step_deg} deg"
        if dp[k] <= limits.min_move_m:
            continue
        chord = math.atan2(d[k, 1], d[k, 0])
        lo, hi = min(0.0, dyaw[k]), max(0.0, dyaw[k])
        slip = math.radians(limits.max_slip_deg)

        def excess(offset: float, lo: float = lo, hi: float = hi) -> float:
            e = float(wrap_angle(offset))
            return max(lo - e, e - hi, 0.0)

        worst = excess(chord - pyaw[k])
        if limits.allow_reverse:
            worst = min(worst, excess(chord + math.pi - pyaw[k]))
        if worst > slip:
            return (
                f"sideways motion at step {k}: direction of travel is {math.degrees(worst):.1f} deg outside "
                f"the heading range (> {limits.max_slip_deg} deg)"
            )
    return None


def sample_metrics(
    pred_xy: np.ndarray,
    pred_yaw: np.ndarray,
    gt_xy: np.ndarray,
    gt_yaw: np.ndarray,
    obstacle_map: np.ndarray | None = None,
    resolution_m: float = 0.05,
    origin_xy: Sequence[float] = (0.0, 0.0),
    limits: Plausibility = Plausibility(),
    margin_m: float = 0.01,
) -> dict:
    """Per-sample errors and success flags; positions in metres, angles in degrees."""
    pxy = np.asarray(pred_xy, dtype=np.float64)
    gxy = np.asarray(gt_xy, dtype=np.float64)
    pyaw = np.asarray(pred_yaw, dtype=np.float64)
    gyaw = np.asarray(gt_yaw, dtype=np.float64)
    if pxy.shape != gxy.shape or pxy.ndim != 2 or pxy.shape[1] != 2:
        raise ValueError(f"pred_xy {pxy.shape} and gt_xy {gxy.shape} must both be (Q, 2)")
    if pyaw.shape != gyaw.shape or pyaw.shape != (len(pxy),):
        raise ValueError(f"pred_yaw {pyaw.shape} and gt_yaw {gyaw.shape} must both be ({len(pxy)},)")
    pos_err = np.linalg.norm(pxy - gxy, axis=1)
    yaw_err = np.degrees(np.abs(wrap_angle(pyaw - gyaw)))
    out = {
        "l2_m": float(pos_err.mean()),
        "aer_deg": float(yaw_err.mean()),
        "fdpe_m": float(pos_err[-1]),
        "fdoe_deg": float(yaw_err[-1]),
    }
    out["final_ok"] = bool(out["fdpe_m"] < FDPE_THRESHOLD_M and out["fdoe_deg"] < FDOE_THRESHOLD_DEG)
    hit = None
    if obstacle_map is not None and np.size(obstacle_map):
        hit = first_collision(pxy, pyaw, obstacle_map, resolution_m, origin_xy, margin_m=margin_m)
    out["collision_free"] = hit is None
    out["collision_at"] = hit
    reason = plausibility_violation(pxy, pyaw, limits)
    out["plausible"] = reason is None
    out["implausible_reason"] = reason
    out["success"] = bool(out["final_ok"] and out["collision_free"] and out["plausible"])
    return out


def aggregate(per_sample: Iterable[dict]) -> dict:
    """The table row: means of the errors and SR in percent (plus the rates of each SR rule)."""
    rows = list(per_sample)
    if not rows:
        raise ValueError("aggregate: no samples")

    def mean(k: str) -> float:
        return float(np.mean([r[k] for r in rows]))

    return {
        "n": len(rows),
        "l2_m": mean("l2_m"),
        "aer_deg": mean("aer_deg"),
        "fdpe_m": mean("fdpe_m"),
        "fdoe_deg": mean("fdoe_deg"),
        "sr_pct": 100.0 * mean("success"),
        "final_ok_pct": 100.0 * mean("final_ok"),
        "collision_free_pct": 100.0 * mean("collision_free"),
        "plausible_pct": 100.0 * mean("plausible"),
        # SR without the plausibility rule: the final pose within the SR thresholds and the path
        # collision-free, i.e. a path the controller can dock along (it re-times the path into
        # turns and straights, so a sideways first step does not stop it). Checkpoint selection.
        "dockable_pct": 100.0 * float(np.mean([r["final_ok"] and r["collision_free"] for r in rows])),
    }


#: start-distance bands of the SR breakdown (metres from the dock's virtual point)
DISTANCE_BANDS_M = ((1.5, 2.5), (2.5, 4.0))
#: the SR conditions a sample can fail, in the order the breakdown lists them
FAILING_CONDITIONS = ("final_position", "final_heading", "collision", "plausibility")


def failed_conditions(row: dict) -> list[str]:
    """Which of the SR conditions a per-sample row fails (empty for a success)."""
    out = []
    if not row["fdpe_m"] < FDPE_THRESHOLD_M:
        out.append("final_position")
    if not row["fdoe_deg"] < FDOE_THRESHOLD_DEG:
        out.append("final_heading")
    if not row["collision_free"]:
        out.append("collision")
    if not row["plausible"]:
        out.append("plausibility")
    return out


def _band(d: float) -> str:
    for lo, hi in DISTANCE_BANDS_M:
        if lo <= d < hi or (hi == DISTANCE_BANDS_M[-1][1] and d == hi):
            return f"{lo:g}-{hi:g} m"
    return "other"


def sr_breakdown(rows: Sequence[dict], metas: Sequence[dict]) -> dict:
    """SR by start distance band and by scene, and how many samples fail each SR condition.

    ``metas``: each row's sample meta (``start.distance_m``, ``scene``). ``failing`` counts, per
    condition, the samples that fail it (``any``) and those that fail it alone (``only``): the
    ``only`` column is what fixing that one condition would add to SR.
    """
    if len(rows) != len(metas):
        raise ValueError(f"sr_breakdown: {len(rows)} rows but {len(metas)} metas")

    def group(key) -> dict[str, dict]:
        groups: dict[str, list[bool]] = {}
        for r, m in zip(rows, metas, strict=True):
            groups.setdefault(key(m), []).append(bool(r["success"]))
        return {k: {"n": len(v), "sr_pct": 100.0 * float(np.mean(v))} for k, v in sorted(groups.items())}

    failing = {c: {"any": 0, "only": 0} for c in FAILING_CONDITIONS}
    for r in rows:
        f = failed_conditions(r)
        for c in f:
            failing[c]["any"] += 1
        if len(f) == 1:
            failing[f[0]]["only"] += 1
    return {
        "n": len(rows),
        "by_distance": group(lambda m: _band(float(m.get("start", {}).get("distance_m", float("nan"))))),
        "by_scene": group(lambda m: str(m.get("scene", "?"))),
        "failing": failing,
    }


def format_breakdown(b: dict) -> list[str]:
    """Markdown lines of :func:`sr_breakdown`."""
    n = b["n"]
    out = ["| Start distance | n | SR |", "|---|--:|--:|"]
    out += [f"| {k} | {v['n']} | {v['sr_pct']:.1f}% |" for k, v in b["by_distance"].items()]
    out += ["", "| Scene | n | SR |", "|---|--:|--:|"]
    out += [f"| {k} | {v['n']} | {v['sr_pct']:.1f}% |" for k, v in b["by_scene"].items()]
    out += ["", "| Failing condition | samples failing it | failing it alone |", "|---|--:|--:|"]
    out += [
        f"| {c.replace('_', ' ')} | {v['any']} ({100.0 * v['any'] / n:.1f}%) | "
        f"{v['only']} ({100.0 * v['only'] / n:.1f}%) |"
        for c, v in b["failing"].items()
    ]
    return out


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a success rate (95 % by default), in percent."""
    if n <= 0:
        raise ValueError(f"wilson_interval: n must be > 0, got {n}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return 100.0 * max(0.0, centre - half), 100.0 * min(1.0, centre + half)
