"""Dynamic Window Approach (DWA) local controller that tracks a docking plan in the odometry frame.

Why a segment-aware DWA: VPG plans (and DVDP predictions) contain in-place rotations, i.e.
several poses at one position. A plain DWA that scores distance to a carrot cannot express
"turn here without moving", so the plan is split into *rotate* segments (consecutive poses
closer than ``rotation_eps_m``) and *translate* segments. Rotations are executed in place
with a rate law that respects the angular acceleration limit and is checked for footprint
sweep collisions; translations use the classical dynamic window over ``(v, w)``:

* the window is the set of velocities reachable within one control period under the SCOUT
  Mini's linear and angular acceleration limits, intersected with the velocity limits;
* each sample is forward-simulated as a constant-``(v, w)`` arc over ``horizon_s``;
* the score sums path following (mean cross-track distance), progress along the path,
  heading (against the path tangent), clearance (LiDAR points against the robot's
  rectangular footprint) and speed; trajectories whose footprint comes closer than
  ``clearance_margin_m`` to any point are inadmissible.

Near the dock the caller passes ``ignore_region`` (a box in ``base_link`` around the dock) so
the dock itself is not an obstacle, as Nav2's docking server does. The final centimetres of
the last segment are driven slowly and straight (``w = 0``).

Collision checking is exact point-to-rectangle distance, vectorised in numpy, on points
cropped to the reachable disc and thinned on a ``voxel_m`` grid; the thinning error (half a
cell diagonal) is added to the margin so the check stays conservative.

Speed (the controller must run far inside its period on two cores shared with the simulator):
the crop and voxel sort are done once per LiDAR frame (content-keyed cache; only the ignore
region, which moves with the pose, is applied per cycle), and arc clearances are computed only
where they can matter (below ``clearance_soft_m`` on the horizon, below the contact threshold
on the probe) by grouping poses on a coarse grid and culling points by distance to each cell.
Both are exact: decisions are bit-for-bit those of the unoptimised version
(``tests/test_dwa_golden.py``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bridge.geometry import points_to_frame, wrap_angle_lo

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DwaParams:
    """Limits, sampling and weights. Defaults are docking limits for the AgileX SCOUT Mini.

    The SCOUT Mini can do ~2.7 m/s (AgileX spec sheet); docking uses far lower speeds, as
    Nav2's docking defaults do (0.15-0.25 m/s). Footprint: 0.612 m x 0.580 m (AgileX spec,
    length x width), ``base_link`` at its centre unless ``footprint_offset_x_m`` says otherwise.
    """

    v_max: float = 0.35
    v_min: float = 0.0
    w_max: float = 1.0
    acc_lin: float = 0.8
    acc_ang: float = 2.0
    control_period_s: float = 0.05
    horizon_s: float = 1.5
    sim_dt_s: float = 0.1
    n_v: int = 7
    n_w: int = 15
    w_path: float = 5.0
    w_progress: float = 3.0
    w_heading: float = 0.4
    w_clearance: float = 0.08
    w_speed: float = 0.2
    w_obstacle: float = 3.0
    probe_length_m: float = 2.0
    probe_max_s: float = 6.0
    probe_steps: int = 12
    footprint_length_m: float = 0.612
    footprint_width_m: float = 0.580
    footprint_offset_x_m: float = 0.0
    clearance_margin_m: float = 0.03
    clearance_soft_m: float = 0.35
    voxel_m: float = 0.02
    voxel_far_m: float = 0.08
    rotation_eps_m: float = 0.005
    yaw_tol_rad: float = 0.015
    pos_tol_m: float = 0.01
    goal_tol_m: float = 0.004
    slow_zone_m: float = 0.35
    slow_speed: float = 0.1
    final_straight_m: float = 0.08
    final_speed: float = 0.04
    rot_kp: float = 2.5
    rot_min_w: float = 0.08

    def __post_init__(self) -> None:
        for name in ("v_max", "w_max", "acc_lin", "acc_ang", "control_period_s", "horizon_s", "sim_dt_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DwaParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.n_v < 2 or self.n_w < 3:
            raise ValueError(f"DwaParams: need n_v >= 2 and n_w >= 3, got {self.n_v}, {self.n_w}")
        if self.v_min > 0:
            raise ValueError(f"DwaParams.v_min must be <= 0 (stopping must be possible), got {self.v_min}")


@dataclass(frozen=True)
class BoxRegion:
    """Oriented box in ``base_link`` (centre, yaw, half extents); points inside are ignored."""

    cx: float
    cy: float
    yaw: float
    half_length: float
    half_width: float

    def contains(self, pts: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx = pts[:, 0] - self.cx
        dy = pts[:, 1] - self.cy
        lx = c * dx + s * dy
        ly = -s * dx + c * dy
        return (np.abs(lx) <= self.half_length) & (np.abs(ly) <= self.half_width)


def _pose_terms(poses: np.ndarray, params: DwaParams) -> tuple[np.ndarray, ...]:
    """Per-pose float32 ``(cos, sin, tx, ty)`` of the point-to-footprint transform (flat poses).

    Local point = R^T p - R^T t: the pose translation is rotated once instead of every point.
    Computed exactly as the original single-function version did, so every distance is
    bit-identical whatever subset of points or poses it is evaluated on.
    """
    c = np.cos(poses[:, 2]).astype(np.float32)
    s = np.sin(poses[:, 2]).astype(np.float32)
    tx = (c * poses[:, 0] + s * poses[:, 1] + params.footprint_offset_x_m).astype(np.float32)
    ty = (-s * poses[:, 0] + c * poses[:, 1]).astype(np.float32)
    return c, s, tx, ty


def _tile_sq_distance(
    c: np.ndarray,
    s: np.ndarray,
    tx: np.ndarray,
    ty: np.ndarray,
    points32: np.ndarray,
    hl,
    hw,
    tile: int = 32768,
) -> np.ndarray:
    """Squared point-to-rectangle distance, min over ``points32`` (N,2 float32), per pose (float32).

    Chunks of points are sized so each temporary (poses x chunk) stays about ``tile`` elements:
    in-cache temporaries are what makes this loop fast, not fewer operations.
    """
    n = len(c)
    best = np.full(n, np.inf, dtype=np.float32)
    chunk = max(8, tile // max(n, 1))
    c, s, tx, ty = c[:, None], s[:, None], tx[:, None], ty[:, None]
    for i in range(0, len(points32), chunk):
        px = points32[None, i : i + chunk, 0]
        py = points32[None, i : i + chunk, 1]
        ex = c * px
        ex += s * py
        ex -= tx
        np.abs(ex, out=ex)
        ex -= hl
        np.maximum(ex, 0.0, out=ex)
        ey = c * py
        ey -= s * px
        ey -= ty
        np.abs(ey, out=ey)
        ey -= hw
        np.maximum(ey, 0.0, out=ey)
        ex *= ex
        ey *= ey
        ex += ey
        np.minimum(best, ex.min(axis=1), out=best)
    return best


def footprint_distance(
    points: np.ndarray, poses: np.ndarray, params: DwaParams, chunk: int = 256
) -> np.ndarray:
    """Min distance from ``points`` (N,2) to the footprint at each of ``poses`` (..., 3); 0 inside.

    Everything is in one frame. Returns an array shaped like ``poses[..., 0]``. Arithmetic is
    float32 (half the memory traffic; centimetre distances lose nothing). ``chunk`` is kept for
    compatibility; chunks are now sized to keep temporaries in cache.
    """
    shape = poses.shape[:-1]
    flat = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.full(shape, np.inf)
    c, s, tx, ty = _pose_terms(flat, params)
    pts32 = np.asarray(points, dtype=np.float32)[:, :2]
    hl, hw = np.float32(params.footprint_length_m / 2), np.float32(params.footprint_width_m / 2)
    best = _tile_sq_distance(c, s, tx, ty, pts32, hl, hw)
    return np.sqrt(best).astype(np.float64).reshape(shape)


def _circumradius(params: DwaParams) -> float:
    """Radius around ``base_link`` of the disc that contains the footprint."""
    return math.hypot(
        params.footprint_length_m / 2 + abs(params.footprint_offset_x_m), params.footprint_width_m / 2
    )


def footprint_distance_below(
    points: np.ndarray, poses: np.ndarray, params: DwaParams, limit: float, cell_m: float = 0.2
) -> np.ndarray:
    """Like :func:`footprint_distance`, exact where the distance is ``<= limit``; beyond, inf or exact.

    Why: the DWA only needs clearances up to ``clearance_soft_m`` (the clearance cost saturates
    there) and contacts (``<= threshold``) on its probe. Poses are grouped by a ``cell_m`` grid
    on their centres; each group is checked only against the points within
    ``circumradius + limit`` of any pose in its cell (plus 1 mm so float32 rounding can never
    move a point across ``limit``). A point that far from a pose's centre is farther than
    ``limit`` from its footprint, so dropping it cannot change any value ``<= limit``, and the
    values kept are bit-identical to :func:`footprint_distance`'s.
    """
    shape = poses.shape[:-1]
    flat = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0 or len(flat) == 0 or not limit >= 0:  # distances are >= 0: none <= limit < 0
        return np.full(shape, np.inf)
    out = np.full(len(flat), np.inf, dtype=np.float32)
    pts32 = np.asarray(points, dtype=np.float32)[:, :2]
    c, s, tx, ty = _pose_terms(flat, params)
    hl, hw = np.float32(params.footprint_length_m / 2), np.float32(params.footprint_width_m / 2)
    reach = _circumradius(params) + limit + 1e-3 + cell_m * math.sqrt(0.5)
    reach2 = np.float32(reach * reach)
    kxy = np.floor(flat[:, :2] / cell_m).astype(np.int64)
    kx0, ky0 = kxy.min(axis=0)
    key = (kxy[:, 0] - kx0) * (int(kxy[:, 1].max() - ky0) + 1) + (kxy[:, 1] - ky0)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    bounds = np.flatnonzero(ks[1:] != ks[:-1]) + 1
    starts = np.concatenate(([0], bounds))
    ends = np.concatenate((bounds, [len(ks)]))
    px, py = pts32[:, 0], pts32[:, 1]
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        idx = order[a:b]
        cx = np.float32((kxy[idx[0], 0] + 0.5) * cell_m)
        cy = np.float32((kxy[idx[0], 1] + 0.5) * cell_m)
        dx = px - cx
        dy = py - cy
        dx *= dx
        dy *= dy
        dx += dy
        near = dx <= reach2
        if not near.any():
            continue
        out[idx] = _tile_sq_distance(c[idx], s[idx], tx[idx], ty[idx], pts32[near], hl, hw)
    return np.sqrt(out).astype(np.float64).reshape(shape)


@dataclass
class _Segment:
    kind: str  # "rotate" | "translate"
    i0: int
    i1: int
    yaw_target: float = 0.0
    pts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def length(self) -> float:
        return float(self.s[-1]) if len(self.s) else 0.0


def _densify(pts: np.ndarray, step: float) -> np.ndarray:
    """Insert points so consecutive ones are at most ``step`` apart (each original kept).

    Vectorised, bit-identical to the per-segment loop it replaced: the per-segment count
    ``ceil(|b - a| / step)`` is recomputed with the 1-D norm wherever the vectorised norm puts
    the quotient within 1e-9 of an integer (VPG plans use ``step`` itself as their spacing).
    """
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) < 2:
        return pts[:1].copy()
    d = pts[1:] - pts[:-1]
    q = np.linalg.norm(d, axis=1) / step
    n = np.ceil(q)
    for i in np.flatnonzero(np.abs(q - np.round(q)) <= 1e-9 * np.maximum(q, 1.0)):
        n[i] = math.ceil(float(np.linalg.norm(d[i])) / step)
    n = np.maximum(n, 1).astype(np.int64)
    seg = np.repeat(np.arange(len(d)), n)
    start = np.cumsum(n) - n
    j = np.arange(len(seg)) - np.repeat(start, n) + 1  # 1 .. n within each segment
    f = (j / n[seg])[:, None]
    return np.concatenate([pts[:1], pts[:-1][seg] + f * d[seg]], axis=0)


def split_segments(path_xy: np.ndarray, path_yaw: np.ndarray, params: DwaParams) -> list[_Segment]:
    """Split a plan into rotate / translate segments (see the module docstring)."""
    n = len(path_xy)
    if n < 2:
        return []
    step = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    rot = step < params.rotation_eps_m
    segs: list[_Segment] = []
    i = 0
    while i < n - 1:
        j = i
        while j < n - 1 and rot[j] == rot[i]:
            j += 1
        if rot[i]:
            dyaw = float(np.sum(wrap_angle_lo(np.diff(path_yaw[i : j + 1]))))
            if abs(dyaw) > params.yaw_tol_rad * 0.5:
                segs.append(_Segment("rotate", i, j, yaw_target=float(path_yaw[j])))
        else:
            pts = _densify(path_xy[i : j + 1], 0.02)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            if s[-1] > params.pos_tol_m * 0.5:
                segs.append(_Segment("translate", i, j, pts=pts, s=s))
        i = j
    return segs


class _FrameCache:
    """Per-frame part of the obstacle preparation (see ``DwaController._prepare_points``).

    Same result, point for point and in the same order, as cropping, removing the ignore region
    and then keeping the first point of each voxel: each voxel group is sorted once per frame by
    a 1-D cell key (stable, so ties keep frame order); per cycle the points inside the region are
    dropped from that order and the first survivor of each cell is kept.
    """

    def __init__(self, src: np.ndarray, p: DwaParams) -> None:
        self.src = src.copy()
        pts = np.asarray(src, dtype=np.float64)[:, :2]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        circ = _circumradius(p)
        v_reach = max(abs(p.v_max), abs(p.v_min)) * p.horizon_s
        reach = max(v_reach, p.probe_length_m) + circ + p.clearance_soft_m
        r2 = np.einsum("ij,ij->i", pts, pts)
        keep = r2 <= reach * reach
        self.crop = pts[keep]
        self.groups: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.voxel = p.voxel_m > 0 and len(self.crop) > 0
        if self.voxel:
            # Fine cells where the horizon's footprints can reach (admissibility), coarse cells
            # beyond (only the probe's obstacle cost sees those; the brake check needs < 0.1 m).
            near_r = v_reach + circ + p.clearance_soft_m
            near = r2[keep] <= near_r * near_r
            for sel, cell in ((near, p.voxel_m), (~near, max(p.voxel_far_m, p.voxel_m))):
                idx = np.flatnonzero(sel)
                if not len(idx):
                    continue
                k = np.floor(self.crop[idx] / cell).astype(np.int64)
                k -= k.min(axis=0)
                key = k[:, 0] * (int(k[:, 1].max()) + 1) + k[:, 1]
                order = np.argsort(key, kind="stable")
                self.groups.append((idx, key, order))
        self._no_region = self._thin(None)

    def matches(self, src: np.ndarray) -> bool:
        a = self.src
        if a.shape != src.shape or a.dtype != src.dtype:
            return False
        return bool(np.array_equal(a, src, equal_nan=a.dtype.kind in "fc"))

    def _thin(self, keep: np.ndarray | None) -> np.ndarray:
        if not self.voxel:
            return self.crop if keep is None else self.crop[keep]
        out = []
        for idx, key, order in self.groups:
            o = order if keep is None else order[keep[idx][order]]
            if not len(o):
                continue
            ks = key[o]
            first = np.empty(len(o), dtype=bool)
            first[0] = True
            np.not_equal(ks[1:], ks[:-1], out=first[1:])
            out.append(self.crop[idx[np.sort(o[first])]])
        return np.concatenate(out) if out else self.crop[:0]

    def points(self, region: BoxRegion | None) -> np.ndarray:
        if region is None or not len(self.crop):
            return self._no_region
        return self._thin(~region.contains(self.crop))


class DwaController:
    """Stateful tracker: remembers which segment of the current plan it is in and its progress.

    A new plan (different arrays) resets the progress. ``compute`` is pure numpy and never
    blocks; call it at ``params.control_period_s``.
    """

    def __init__(self, params: DwaParams | None = None) -> None:
        self.params = params or DwaParams()
        self._path_key: tuple | None = None
        self._frame: _FrameCache | None = None
        self._segs: list[_Segment] = []
        self._seg_idx = 0
        self._s_prog = 0.0
        p = self.params
        self._t = np.arange(1, int(round(p.horizon_s / p.sim_dt_s)) + 1) * p.sim_dt_s

    # ----------------------------------------------------------------- plan bookkeeping
    def reset(self) -> None:
        """Forget the plan (the next ``compute`` starts tracking from its first segment)."""
        self._path_key = None
        self._segs = []
        self._seg_idx = 0
        self._s_prog = 0.0

    def _set_path(self, path_xy: np.ndarray, path_yaw: np.ndarray) -> None:
        key = (path_xy.shape, path_xy.tobytes(), path_yaw.tobytes())
        if key == self._path_key:
            return
        self._path_key = key
        self._segs = split_segments(path_xy, path_yaw, self.params)
        self._seg_idx = 0
        self._s_prog = 0.0

    def remaining_translation_m(self, pose_xy: np.ndarray | None = None) -> float:
        """Path length still to drive (current segment's remainder plus later segments)."""
        total = 0.0
        for k, seg in enumerate(self._segs[self._seg_idx :]):
            if seg.kind == "translate":
                total += seg.length - (self._s_prog if k == 0 else 0.0)
        return max(total, 0.0)

    @property
    def segment_index(self) -> int:
        return self._seg_idx

    @property
    def n_segments(self) -> int:
        return len(self._segs)

    # ----------------------------------------------------------------- helpers
    def _window(self, v: float, w: float, v_cap: float) -> tuple[float, float, float, float]:
        p = self.params
        dt = p.control_period_s
        v_lo = max(p.v_min, v - p.acc_lin * dt)
        v_hi = min(v_cap, v + p.acc_lin * dt)
        if v_hi < v_lo:  # above the cap: brake as hard as allowed, never above the limits
            v_lo = v_hi = min(v_lo, p.v_max)
        w_lo = max(-p.w_max, w - p.acc_ang * dt)
        w_hi = min(p.w_max, w + p.acc_ang * dt)
        if w_hi < w_lo:  # measured rate beyond the limit: the limit wins over the acceleration
            w_lo = w_hi = min(max(w, -p.w_max), p.w_max)
        return v_lo, v_hi, w_lo, w_hi

    def _brake(self, v: float, w: float) -> tuple[float, float]:
        p = self.params
        dt = p.control_period_s
        v_n = math.copysign(max(abs(v) - p.acc_lin * dt, 0.0), v)
        w_n = math.copysign(max(abs(w) - p.acc_ang * dt, 0.0), w)
        return v_n, w_n

    def _arcs(self, v: np.ndarray, w: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Poses (M, K, 3) in the current base_link frame of constant (v, w) arcs at times t."""
        v = v[:, None]
        w = w[:, None]
        t = t[None, :] if t.ndim == 1 else t
        th = w * t
        small = np.abs(w) < 1e-6
        w_safe = np.where(small, 1.0, w)
        x = np.where(small, v * t, v / w_safe * np.sin(th))
        y = np.where(small, 0.5 * v * w * t * t, v / w_safe * (1.0 - np.cos(th)))
        return np.stack([x, y, th], axis=-1)

    def _prepare_points(self, obstacles_xy: np.ndarray | None, ignore_region: BoxRegion | None) -> np.ndarray:
        """Finite points within reach, outside ``ignore_region``, thinned on the voxel grids.

        Everything that does not depend on ``ignore_region`` (which moves with the pose every
        cycle) is done once per LiDAR frame: a 10 Hz frame feeds 2-3 cycles of a 25 Hz
        controller. The cache is keyed by content (an equality check, tens of microseconds), so a
        caller that refills one array in place still gets a fresh result.
        """
        if obstacles_xy is None or len(obstacles_xy) == 0:
            return np.zeros((0, 2))
        src = np.asarray(obstacles_xy)
        if src.ndim != 2 or src.shape[1] < 2:
            raise ValueError(f"DwaController.compute: obstacles_xy must be (N,2), got {src.shape}")
        fc = self._frame
        if fc is None or not fc.matches(src):
            fc = self._frame = _FrameCache(src, self.params)
        return fc.points(ignore_region)

    # ----------------------------------------------------------------- main entry
    def compute(
        self,
        pose: tuple[float, float, float],
        velocity: tuple[float, float],
        path_xy: np.ndarray,
        path_yaw: np.ndarray,
        obstacles_xy: np.ndarray | None,
        ignore_region: BoxRegion | None = None,
    ) -> tuple[float, float, dict[str, Any]]:
        """One control step. ``pose``/path in the odom frame, obstacles in ``base_link``.

        Returns ``(v, w, info)``; ``info`` has ``mode`` (rotate | translate | final | done |
        blocked | no_path), ``goal_reached``, ``blocked``, ``segment``, ``n_segments``,
        ``remaining_m``, ``min_clearance_m``, ``n_points``.
        """
        p = self.params
        path_xy = np.asarray(path_xy, dtype=np.float64)
        path_yaw = np.asarray(path_yaw, dtype=np.float64)
        if path_xy.ndim != 2 or path_xy.shape[1] != 2 or path_yaw.shape != (len(path_xy),):
            raise ValueError(
                "DwaController.compute: need path_xy (L,2) and path_yaw (L,), "
                f"got {path_xy.shape}, {path_yaw.shape}"
            )
        x, y, th = (float(a) for a in pose)
        v0, w0 = (float(a) for a in velocity)
        self._set_path(path_xy, path_yaw)
        pts = self._prepare_points(obstacles_xy, ignore_region)
        info: dict[str, Any] = {
            "goal_reached": False,
            "blocked": False,
            "n_points": int(len(pts)),
            "n_segments": len(self._segs),
        }
        if not self._segs:
            info.update(mode="no_path", segment=0, remaining_m=0.0, min_clearance_m=math.inf)
            return (*self._brake(v0, w0), info)

        here = np.array([x, y])
        cur_clear = float(footprint_distance(pts, np.zeros((1, 3)), p)[0])
        info["min_clearance_m"] = cur_clear
        safety = p.clearance_margin_m + (p.voxel_m * math.sqrt(0.5) if p.voxel_m > 0 else 0.0)
        threshold = min(safety, cur_clear - 1e-4)

        self._advance_segments(here, th)
        info["segment"] = self._seg_idx
        if self._seg_idx >= len(self._segs):
            info.update(mode="done", goal_reached=True, remaining_m=0.0)
            return 0.0, 0.0, info

        seg = self._segs[self._seg_idx]
        if seg.kind == "rotate":
            info["remaining_m"] = self.remaining_translation_m()
            return self._rotate(seg, th, v0, w0, pts, threshold, info)
        return self._translate(seg, (x, y, th), here, v0, w0, pts, threshold, info)

    def _advance_segments(self, here: np.ndarray, th: float) -> None:
        """Step past finished segments (at most all of them in one call)."""
        p = self.params
        while self._seg_idx < len(self._segs):
            seg = self._segs[self._seg_idx]
            if seg.kind == "rotate":
                if abs(float(wrap_angle_lo(seg.yaw_target - th))) <= p.yaw_tol_rad:
                    self._seg_idx += 1
                    self._s_prog = 0.0
                    continue
                break
            end_dir = seg.pts[-1] - seg.pts[-2]
            end_dir /= np.linalg.norm(end_dir)
            last = self._seg_idx == len(self._segs) - 1
            tol = p.goal_tol_m if last else p.pos_tol_m
            if float(np.dot(here - seg.pts[-1], end_dir)) >= -tol:
                self._seg_idx += 1
                self._s_prog = 0.0
                continue
            break

    def _translate(self, seg: _Segment, pose, here, v0: float, w0: float, pts, threshold, info):
        """A translate segment: the final straight, or DWA over sampled arcs scored on the path."""
        p = self.params
        last = self._seg_idx == len(self._segs) - 1
        # Progress along the translate segment (monotonic, local window).
        win = (seg.s >= self._s_prog - 0.05) & (seg.s <= self._s_prog + 1.0)
        idx = np.flatnonzero(win)
        d2 = np.sum((seg.pts[idx] - here) ** 2, axis=1)
        self._s_prog = max(self._s_prog, float(seg.s[idx[int(np.argmin(d2))]]))
        end_dir = seg.pts[-1] - seg.pts[-2]
        end_dir /= np.linalg.norm(end_dir)
        along_to_end = float(-np.dot(here - seg.pts[-1], end_dir))
        remaining_seg = max(along_to_end, 0.0)
        info["remaining_m"] = self.remaining_translation_m()

        if last and along_to_end <= p.final_straight_m:
            return self._final_straight(along_to_end, v0, w0, pts, threshold, info)

        # Speed cap: stop at the segment end; slow zone near the goal.
        v_cap = min(p.v_max, math.sqrt(2.0 * p.acc_lin * 0.6 * remaining_seg))
        v_cap = max(v_cap, p.final_speed if last else 0.03)
        if last and along_to_end <= p.slow_zone_m:
            v_cap = min(v_cap, p.slow_speed)
        # On the last segment the probe stops just past the goal: what lies beyond the docked
        # pose (the dock, the wall behind it) is where the robot is meant to stop, not an obstacle
        # to slow down for (otherwise the slowest arcs look safest and the robot crawls).
        probe_len = min(p.probe_length_m, remaining_seg + 0.05) if last else p.probe_length_m
        V, W, tk, arcs = self._sample_arcs(v0, w0, v_cap, probe_len)
        K = len(self._t)
        traj = arcs[:, :K]
        cross, progress, heading_err = self._path_terms(seg, pose, traj)
        clear, d_coll = self._obstacle_terms(pts, arcs, V, W, tk, threshold)

        # Admissible: collision-free over the horizon and able to brake before the first contact.
        brake_ok = V * V - 2.0 * p.acc_lin * np.maximum(d_coll - 0.02, 0.0) <= 1e-12
        admissible = (clear > threshold) & brake_ok
        obstacle_cost = 1.0 - np.minimum(d_coll, probe_len) / max(probe_len, 1e-6)
        span = max(p.v_max * p.horizon_s, 1e-6)
        cost = (
            p.w_path * cross.mean(axis=1) / span
            - p.w_progress * progress / span
            + p.w_heading * heading_err / math.pi
            + p.w_clearance * p.clearance_soft_m / np.maximum(np.minimum(clear, p.clearance_soft_m), 1e-3)
            + p.w_speed * (p.v_max - V) / p.v_max
            + p.w_obstacle * obstacle_cost
        )
        info["mode"] = "translate"
        moving = (np.abs(V) > 1e-3) | (np.abs(W) > 1e-3)
        if not np.any(admissible & moving):  # standing still is the only safe option
            info.update(mode="blocked", blocked=True)
            return (*self._brake(v0, w0), info)
        cost = np.where(admissible, cost, np.inf)
        k = int(np.argmin(cost))
        # The culled clearance is exact only below the soft limit: report the chosen arc's in full.
        info["traj_clearance_m"] = (
            float(footprint_distance(pts, traj[k], p).min())
            if len(pts) and clear[k] > p.clearance_soft_m
            else float(clear[k])
        )
        return float(V[k]), float(W[k]), info

    def _sample_arcs(self, v0: float, w0: float, v_cap: float, probe_len: float):
        """The dynamic window's samples ``(V, W)``, their times ``tk`` and arcs (M, K + probe, 3).

        One set of arcs per sample: the control horizon (fixed times, scored on the path) and an
        extension to a fixed probe length (why: the arc length to the first footprint contact
        makes arcs heading into an obstacle costly before they become inadmissible; otherwise
        slow straight arcs stay admissible until the robot is wedged: classic DWA's "dist").
        """
        p = self.params
        v_lo, v_hi, w_lo, w_hi = self._window(v0, w0, v_cap)
        vs = np.linspace(v_lo, v_hi, p.n_v)
        ws = np.linspace(w_lo, w_hi, p.n_w)
        if w_lo < 0 < w_hi:
            ws = np.sort(np.append(ws, 0.0))
        V, W = (a.ravel() for a in np.meshgrid(vs, ws, indexing="ij"))
        K = len(self._t)
        t_probe = np.clip(probe_len / np.maximum(np.abs(V), 0.05), p.horizon_s, p.probe_max_s)
        t_probe = np.minimum(t_probe, np.maximum(p.horizon_s, probe_len / np.maximum(np.abs(V), 1e-3)))
        ext = np.linspace(1.0 / p.probe_steps, 1.0, p.probe_steps)[None, :]
        tk = np.concatenate(
            [np.broadcast_to(self._t, (len(V), K)), p.horizon_s + (t_probe[:, None] - p.horizon_s) * ext], 1
        )
        return V, W, tk, self._arcs(V, W, tk)  # arcs in base_link

    def _path_terms(self, seg: _Segment, pose, traj: np.ndarray):
        """Per arc: mean cross-track distance samples, progress along the path, end heading error."""
        p = self.params
        th = pose[2]
        # Local path (remaining part of this segment) in base_link.
        sel = (seg.s >= self._s_prog - 0.02) & (seg.s <= self._s_prog + p.v_max * p.horizon_s + 0.5)
        lp = points_to_frame(pose, seg.pts[sel])
        ls = seg.s[sel]
        tang = np.diff(seg.pts, axis=0)
        tang_yaw = np.arctan2(tang[:, 1], tang[:, 0])
        tang_yaw = np.append(tang_yaw, tang_yaw[-1])[sel] - th

        d2 = traj[:, :, None, 0] - lp[None, None, :, 0]  # (M, K, S); in place, same arithmetic
        ddy = traj[:, :, None, 1] - lp[None, None, :, 1]
        d2 *= d2
        ddy *= ddy
        d2 += ddy
        nearest = d2.argmin(axis=2)
        cross = np.sqrt(np.take_along_axis(d2, nearest[..., None], axis=2)[..., 0])
        end_near = nearest[:, -1]
        progress = ls[end_near] - self._s_prog
        heading_err = np.abs(wrap_angle_lo(traj[:, -1, 2] - tang_yaw[end_near]))
        return cross, progress, heading_err

    def _obstacle_terms(self, pts, arcs: np.ndarray, V, W, tk, threshold: float):
        """Per arc: clearance over the horizon and arc length to the first contact (inf: none)."""
        p = self.params
        K = len(self._t)
        clear = np.full(len(V), np.inf)
        d_coll = np.full(len(V), np.inf)
        if len(pts):
            # Only clearances up to clearance_soft_m matter to the cost (it saturates there) and
            # only contacts to the probe: distances beyond are culled (exact, see the function).
            fd = np.empty(arcs.shape[:2])
            fd[:, :K] = footprint_distance_below(pts, arcs[:, :K], p, max(p.clearance_soft_m, threshold))
            fd[:, K:] = footprint_distance_below(pts, arcs[:, K:], p, threshold)
            clear = fd[:, :K].min(axis=1)
            hit = fd <= threshold
            first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
            arc_len = (np.abs(V)[:, None] + 0.35 * np.abs(W)[:, None]) * tk  # a radian counts ~0.35 m
            d_coll = np.where(first >= 0, arc_len[np.arange(len(V)), np.maximum(first, 0)], np.inf)
        return clear, d_coll

    def _rotate(self, seg: _Segment, th: float, v0: float, w0: float, pts, threshold, info):
        p = self.params
        err = float(wrap_angle_lo(seg.yaw_target - th))
        # Rate law: P control capped by the rate from which we can still stop at the target.
        w_des = math.copysign(
            max(min(p.rot_kp * abs(err), math.sqrt(2.0 * p.acc_ang * 0.7 * abs(err)), p.w_max), p.rot_min_w),
            err,
        )
        v_lo, v_hi, w_lo, w_hi = self._window(v0, w0, 0.0)
        v_cmd = min(max(0.0, v_lo), v_hi)
        w_cmd = min(max(w_des, w_lo), w_hi)
        info["mode"] = "rotate"
        if len(pts):
            # Sweep the footprint through the remaining rotation (in place).
            ang = np.linspace(0.0, err, max(2, int(abs(err) / 0.05) + 2))[1:]
            poses = np.stack([np.zeros_like(ang), np.zeros_like(ang), ang], axis=1)
            if float(footprint_distance(pts, poses, p).min()) <= threshold:
                info.update(mode="blocked", blocked=True)
                return (*self._brake(v0, w0), info)
        return v_cmd, w_cmd, info

    def _final_straight(self, along_to_end: float, v0: float, w0: float, pts, threshold, info):
        p = self.params
        info["mode"] = "final"
        v_lo, v_hi, w_lo, w_hi = self._window(v0, w0, p.final_speed)
        w_cmd = min(max(0.0, w_lo), w_hi)
        v_des = min(p.final_speed, max(along_to_end / p.control_period_s, 0.005))
        v_cmd = min(max(v_des, v_lo), v_hi)
        if len(pts):
            dist = np.linspace(0.0, max(along_to_end, 0.0) + 0.01, 8)[1:]
            poses = np.stack([dist, np.zeros_like(dist), np.zeros_like(dist)], axis=1)
            if float(footprint_distance(pts, poses, p).min()) <= threshold:
                info.update(mode="blocked", blocked=True)
                return (*self._brake(v0, w0), info)
        return v_cmd, w_cmd, info
