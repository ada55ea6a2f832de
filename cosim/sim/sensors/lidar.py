"""Simulated Livox MID-360: non-repetitive scan, mj_multiRay casting, motion distortion.

No transport here: the LiDAR node (lead) calls ``Mid360.step(now)`` every world tick; when a
100 ms sweep completes it gets the frame as N x 4 float32 (x, y, z, intensity) in
``livox_frame`` (the ``mid360`` site: x forward, z up), the layout of a PointCloud2 with
four FLOAT32 fields and ``point_step`` 16.

Device numbers (Livox Mid-360 User Manual v1.2 and datasheet, "Specs"): 360 deg x 59 deg
field of view from -7 to +52 deg, 200,000 points/s, 10 Hz frames, blind zone 0.1 m, range
40 m at 10 % reflectivity (70 m at 80 %), range precision 2 cm (1 sigma at 10 m), angular
precision < 0.15 deg (1 sigma), four laser lines, reflectivity 0-150 for diffuse targets.

Scan pattern. The ``mujoco-lidar`` package (MIT, 39 MB wheel, pulls scipy/pynput/matplotlib)
ships a recorded MID-360 angle table (800,000 rays = 4 s). It was evaluated and not added:
we only need the pattern, which is simple enough to reproduce. Its structure: four lines a
few degrees apart in elevation, azimuth turning fast (about 182 rev/s), elevation swept up
and down about once per frame. ``scan_angles`` reproduces that with incommensurate
frequencies so that it never repeats. Coverage of 1 deg x 1 deg cells over the FOV
(``coverage`` below, measured over 1 / 2 / 5 / 10 frames): table 0.62 / 0.81 / 0.95 / 0.96,
this pattern 0.65 / 0.82 / 0.98 / 1.00; at 0.5 deg cells table 0.21 / 0.37 / 0.65 / 0.83,
this pattern 0.21 / 0.36 / 0.66 / 0.91.

Motion distortion. A real sweep takes 100 ms and the driver reports every point in the
sensor frame at the instant it was measured. ``scan_slice(t0, t1)`` casts the points whose
firing times lie in ``[t0, t1)`` from the sensor pose in ``data`` now, and expresses them in
that same pose; calling it every world tick while the robot moves accumulates exactly the
distortion of a real sweep.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from cosim.sim.sensors import corruptors as C
from cosim.sim.sensors.d455 import _from_dict

log = logging.getLogger(__name__)

__all__ = [
    "Mid360Config",
    "Mid360Imperfections",
    "Mid360",
    "ScanPattern",
    "scan_angles",
    "coverage",
    "encode_points",
]


@dataclass
class Mid360Imperfections:
    enabled: bool = True
    range_sigma_m: float = 0.02
    angular_sigma_deg: float = 0.15
    dropout_rate: float = 0.0

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "mid360.imperfections") -> Mid360Imperfections:
        return _from_dict(cls, d, where)


@dataclass
class Mid360Config:
    """LiDAR configuration; defaults are the device's (see module docstring)."""

    rate_hz: float = 10.0
    point_rate_hz: float = 200_000.0
    lines: int = 4
    elev_min_deg: float = -7.0
    elev_max_deg: float = 52.0
    min_range_m: float = 0.1
    max_range_m: float = 40.0
    site: str = "mid360"
    exclude_body: str | None = None  # None: the body carrying the site; its whole robot is self-filtered
    geomgroup: tuple[int, int, int, int, int, int] = (1, 1, 1, 1, 1, 1)
    run_kinematics: bool = True
    # pattern frequencies (see scan_angles)
    azimuth_rev_hz: float = 182.3
    elevation_sweep_hz: float = 10.137
    wiggle_deg: float = 1.2
    wiggle_hz: float = 1001.7
    line_phase: float = 0.025
    imperfections: Mid360Imperfections = field(default_factory=Mid360Imperfections)

    def __post_init__(self):
        if not 0 < self.rate_hz <= 50:
            raise ValueError(f"Mid360Config.rate_hz: must be in (0, 50], got {self.rate_hz}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError(
                f"Mid360Config: need 0 <= min_range_m < max_range_m, got "
                f"{self.min_range_m}, {self.max_range_m}"
            )
        if self.elev_min_deg >= self.elev_max_deg:
            raise ValueError("Mid360Config: elev_min_deg must be below elev_max_deg")

    @property
    def points_per_frame(self) -> int:
        return int(round(self.point_rate_hz / self.rate_hz))

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "mid360") -> Mid360Config:
        d = dict(d)
        imp = d.pop("imperfections", None)
        cfg = _from_dict(cls, d, where)
        if imp is not None:
            cfg.imperfections = Mid360Imperfections.from_dict(imp, f"{where}.imperfections")
        return cfg


class ScanPattern:
    """The non-repetitive MID-360 pattern, evaluated fast for contiguous runs of firings.

    Point ``k`` fires at ``t = k / point_rate`` on line ``k % lines``. Azimuth turns at
    ``azimuth_rev_hz``; elevation is a triangle sweep over the FOV at ``elevation_sweep_hz``
    (slightly off the frame rate so consecutive frames interleave), each line a phase
    ``line_phase`` behind the previous, plus a small fast wiggle. All frequencies are
    incommensurate with the point rate: the pattern does not repeat.

    Speed: a slice is a contiguous run ``k0 .. k0 + n``, so phases are ``frac(c k0) + c j``
    with ``c j`` cached, and the azimuth and wiggle sinusoids are complex rotations of cached
    unit phasors (one complex multiply instead of trigonometry). Phases stay small, so the
    result is as precise at hour-long sim times as at t = 0.
    """

    def __init__(self, cfg: Mid360Config):
        self.cfg = cfg
        self._n = 0
        self._grow(cfg.points_per_frame)

    def _grow(self, n: int) -> None:
        cfg = self.cfg
        L = cfg.lines
        j = np.arange(n + L, dtype=np.float64)
        dt = 1.0 / cfg.point_rate_hz
        self._az_rot = np.exp(-2j * math.pi * cfg.azimuth_rev_hz * dt * j[:n])
        self._el_ph = cfg.elevation_sweep_hz * dt * j[:n]
        lines = (np.arange(n + L) % L).astype(np.float64)
        self._line_ph = [cfg.line_phase * lines[r : r + n] for r in range(L)]
        self._wig_rot = [
            np.exp(1j * (2 * math.pi * cfg.wiggle_hz * dt * j[:n] + lines[r : r + n])) for r in range(L)
        ]
        self._n = n

    def angles(self, k0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Azimuth in [0, 2 pi) and elevation (rad) of firings ``k0 .. k0 + n - 1``."""
        c, s, el = self._raw(k0, n)
        return np.mod(np.arctan2(s, c), 2 * math.pi), el

    def _raw(self, k0: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.cfg
        if n > self._n:
            self._grow(n)
        t0 = k0 / cfg.point_rate_hz
        r = k0 % cfg.lines
        ph_az = math.fmod(cfg.azimuth_rev_hz * t0, 1.0)
        az = np.exp(-2j * math.pi * ph_az) * self._az_rot[:n]
        ph = math.fmod(cfg.elevation_sweep_hz * t0, 1.0) + self._el_ph[:n] + self._line_ph[r][:n]
        ph -= np.floor(ph)
        ph *= 2.0
        ph -= 1.0
        s = np.abs(ph, out=ph)
        lo, hi = math.radians(cfg.elev_min_deg), math.radians(cfg.elev_max_deg)
        el = s
        el *= hi - lo
        el += lo
        if cfg.wiggle_deg:
            w = (np.exp(2j * math.pi * math.fmod(cfg.wiggle_hz * t0, 1.0)) * self._wig_rot[r][:n]).imag
            el += math.radians(cfg.wiggle_deg) * w
            np.clip(el, lo, hi, out=el)
        return az.real, az.imag, el

    def trig(self, k0: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(cos az, sin az) float64 and (cos el, sin el) float32 of firings ``k0 .. k0 + n - 1``."""
        c, s, el = self._raw(k0, n)
        # float32 trig is ~8x faster than float64 here and off by < 1e-7 (4 um at 40 m); the
        # phases above stay float64, where precision does matter at long sim times
        el32 = el.astype(np.float32)
        return c, s, np.cos(el32), np.sin(el32)

    @staticmethod
    def directions_from_trig(c: np.ndarray, s: np.ndarray, ce: np.ndarray, se: np.ndarray) -> np.ndarray:
        out = np.empty((len(c), 3))
        np.multiply(ce, c, out=out[:, 0])
        np.multiply(ce, s, out=out[:, 1])
        out[:, 2] = se
        return out

    def directions(self, k0: int, n: int) -> np.ndarray:
        """Unit beam directions (n x 3, float64) in livox_frame for firings ``k0 .. k0 + n - 1``."""
        return self.directions_from_trig(*self.trig(k0, n))


def scan_angles(k0: int, n: int, cfg: Mid360Config) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation (rad) of ``n`` firings from global index ``k0`` (see ScanPattern)."""
    return ScanPattern(cfg).angles(k0, n)


def coverage(points_or_angles: np.ndarray, cfg: Mid360Config | None = None, cell_deg: float = 1.0) -> float:
    """Fraction of (cell_deg x cell_deg) azimuth/elevation cells of the FOV hit at least once.

    Accepts N x 2 (azimuth, elevation) in radians or N x >=3 points (directions taken from xyz).
    """
    cfg = cfg or Mid360Config()
    a = np.asarray(points_or_angles, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] < 2:
        raise ValueError(f"coverage: expected N x 2 angles or N x 3+ points, got shape {a.shape}")
    if a.shape[1] >= 3:
        az = np.arctan2(a[:, 1], a[:, 0])
        el = np.arctan2(a[:, 2], np.hypot(a[:, 0], a[:, 1]))
    else:
        az, el = a[:, 0], a[:, 1]
    nb_az = int(round(360 / cell_deg))
    nb_el = int(math.ceil((cfg.elev_max_deg - cfg.elev_min_deg) / cell_deg))
    hist, _, _ = np.histogram2d(
        np.degrees(az) % 360.0,
        np.degrees(el),
        bins=[nb_az, nb_el],
        range=[[0, 360], [cfg.elev_min_deg, cfg.elev_min_deg + nb_el * cell_deg]],
    )
    return float((hist > 0).mean())


def encode_points(points: np.ndarray) -> bytes:
    """Bytes of a PointCloud2 ``data`` field: x, y, z, intensity FLOAT32 little-endian, step 16."""
    p = np.ascontiguousarray(points, dtype="<f4")
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"encode_points: expected N x 4 float32 (x, y, z, intensity), got {p.shape}")
    return p.tobytes()


class Mid360:
    """MID-360 on site ``config.site`` of ``(model, data)``; see module docstring."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        config: Mid360Config | None = None,
        rng: np.random.Generator | int | None = None,
    ):
        self.model, self.data = model, data
        self.config = cfg = config or Mid360Config()
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, cfg.site)
        if self.site_id < 0:
            raise ValueError(f"Mid360: model has no site named {cfg.site!r} (config.site)")
        if cfg.exclude_body is None:
            self.exclude_body = int(model.site_bodyid[self.site_id])
        else:
            self.exclude_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, cfg.exclude_body)
            if self.exclude_body < 0:
                raise ValueError(
                    f"Mid360: model has no body named {cfg.exclude_body!r} (config.exclude_body)"
                )
        root = int(model.body_rootid[self.exclude_body])
        # hits on the robot itself are dropped (the driver's self-filter); static world: none
        self._self_geom = (
            (model.body_rootid[model.geom_bodyid] == root) if root != 0 else np.zeros(model.ngeom, bool)
        )
        self._self_geom = np.append(self._self_geom, False)  # index -1 (no hit) -> not self
        self.reflectivity = self._reflectivity_table()
        self.geomgroup = np.asarray(cfg.geomgroup, dtype=np.uint8)
        if self.geomgroup.shape != (6,):
            raise ValueError(f"Mid360Config.geomgroup: 6 flags expected, got {cfg.geomgroup!r}")
        imp = cfg.imperfections
        g = C.spawn(rng, ["angular", "range", "dropout"])
        self.chain_dir = C.Chain(
            [
                (
                    "angular",
                    C.AngularNoise(
                        g["angular"], sigma_deg=imp.angular_sigma_deg, enabled=imp.angular_sigma_deg > 0
                    ),
                )
            ]
        )
        self.chain_range = C.Chain(
            [
                ("range", C.RangeNoise(g["range"], sigma_m=imp.range_sigma_m, enabled=imp.range_sigma_m > 0)),
                (
                    "dropout",
                    C.ReturnDropout(g["dropout"], rate=imp.dropout_rate, enabled=imp.dropout_rate > 0),
                ),
            ]
        )
        if not imp.enabled:
            self.chain_dir.set_enabled(False)
            self.chain_range.set_enabled(False)
        self.pattern = ScanPattern(cfg)
        # One sweep's worth of beam directions (and their unit tilts) computed at once: a slice
        # per world tick is ~2,000 rays, where numpy's per-call cost is most of the work.
        self._block_k = 0
        self._block_dirs = np.empty((0, 3))
        self._block_trig: tuple[np.ndarray, ...] = ()
        self._block_tilt: np.ndarray | None = None
        # the block's cast (tilted) directions for the angular sigma they were made with
        self._block_cast: np.ndarray | None = None
        self._block_cast_sigma = math.nan
        self._next_k = 0  # global firing index of the next point
        self._frame_start_k = 0
        self._not_self = ~self._self_geom
        # The sweep being accumulated, one row per ray cast: nominal direction, range (-1: no
        # hit), geom id; and per slice (first row, first firing index, rays). Range noise, the
        # filters and the conversion to points run once per sweep in frame() (they do not
        # depend on the pose a slice was cast from).
        self._count = 0
        self._segments: list[tuple[int, int, int]] = []
        self._alloc_sweep(cfg.points_per_frame)
        self._last_keep = np.zeros(0, bool)
        self._last_segments: list[tuple[int, int, int]] = []

    def _reflectivity_table(self) -> np.ndarray:
        """Per-geom Livox reflectivity (0-150 diffuse) from material or geom colour luminance."""
        m = self.model
        rgba = m.geom_rgba.copy()
        has_mat = m.geom_matid >= 0
        rgba[has_mat] = m.mat_rgba[m.geom_matid[has_mat]]
        lum = rgba[:, :3] @ np.array([0.2126, 0.7152, 0.0722])
        return np.append(np.clip(lum, 0, 1) * 150.0, 0.0).astype(np.float32)

    # ------------------------------------------------------------------ casting
    def sensor_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, 3 x 3 rotation) of ``livox_frame`` in the world, from ``data``."""
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(
            3, 3
        ).copy()

    def _cast(self, dirs_local: np.ndarray, dist: np.ndarray, gid: np.ndarray) -> None:
        """Ranges (-1 for no hit) and geom ids into ``dist`` / ``gid`` for unit directions in livox_frame."""
        n = len(dirs_local)
        pos, R = self.sensor_pose()
        vec = np.matmul(dirs_local, R.T).ravel()
        mujoco.mj_multiRay(
            self.model,
            self.data,
            pos,
            vec,
            self.geomgroup,
            1,
            self.exclude_body,
            gid,
            dist,
            None,
            n,
            self.config.max_range_m,
        )

    def scan_slice(self, t0: float, t1: float) -> int:
        """Cast the rays fired in sim time ``[t0, t1)`` from the current pose; returns how many.

        Rays go straight into the sweep's preallocated buffers; which become points (range
        noise, dropouts, blind zone, self hits) is decided per sweep in :meth:`frame`.
        """
        cfg = self.config
        k0 = max(self._next_k, int(math.ceil(t0 * cfg.point_rate_hz - 1e-9)))
        k1 = int(math.ceil(t1 * cfg.point_rate_hz - 1e-9))
        if k1 <= k0:
            return 0
        if cfg.run_kinematics:
            mujoco.mj_kinematics(self.model, self.data)
        self._next_k = k1
        n = k1 - k0
        c = self._count
        if c + n > len(self._dist):
            self._alloc_sweep(max(c + n, 2 * len(self._dist)), keep=c)
        dirs, cast_dirs = self._beams(k0, k1)  # beam pointing error: the beam goes along cast_dirs ...
        self._cast(cast_dirs, self._dist[c : c + n], self._gid[c : c + n])
        self._dirs[c : c + n] = dirs  # ... and is reported along the nominal direction
        self._segments.append((c, k0, n))
        self._count = c + n
        return n

    def _alloc_sweep(self, cap: int, keep: int = 0) -> None:
        old = (self._dirs, self._dist, self._gid) if keep else None
        self._dirs = np.empty((cap, 3))
        self._dist = np.empty(cap)
        self._gid = np.empty(cap, np.int32)
        if old is not None:
            for new, o in zip((self._dirs, self._dist, self._gid), old, strict=True):
                new[:keep] = o[:keep]

    def _beams(self, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray]:
        """Nominal and cast (tilted) unit directions of firings ``k0 .. k1 - 1``.

        Directions come from a block of one sweep of firings computed at once; the tilts are
        drawn once per block too, and scaled by the angular corruptor's sigma *now*, so a
        fault that changes it acts from the next slice. Equals ``pattern.directions`` and
        ``chain_dir`` applied per slice up to which noise samples each ray gets.
        """
        n = k1 - k0
        lo = k0 - self._block_k
        if lo < 0 or k1 - self._block_k > len(self._block_dirs):
            size = max(n, self.config.points_per_frame)
            self._block_k, lo = k0, 0
            self._block_trig = self.pattern.trig(k0, size)
            self._block_dirs = self.pattern.directions_from_trig(*self._block_trig)
            self._block_tilt = None
            self._block_cast = None
        dirs = self._block_dirs[lo : lo + n]
        if self.chain_dir.names() != ["angular"]:  # a corruptor this fast path does not know
            return dirs, self.chain_dir(dirs)
        ang = self.chain_dir["angular"]
        sigma = ang.sigma_rad
        if sigma == 0.0:
            return dirs, dirs
        if self._block_tilt is None:
            # the beam's own (azimuth, elevation) tangent basis: no projection of 3-D noise needed
            self._block_tilt = ang.tangent_from_trig(*self._block_trig)
        if self._block_cast is None or self._block_cast_sigma != sigma:
            # the whole block at once (per slice it was two more numpy calls); a new sigma (a
            # fault) makes it again, so it still acts from the next slice
            self._block_cast = np.multiply(self._block_tilt, sigma, dtype=np.float64)
            self._block_cast += self._block_dirs
            self._block_cast_sigma = sigma
        return dirs, self._block_cast[lo : lo + n]

    def frame(self) -> np.ndarray:
        """The accumulated sweep as N x 4 float32 (x, y, z, intensity) in livox_frame; resets it.

        Per-point firing times (sim seconds) are left in ``last_frame_times``. The returned
        array owns its memory. Range noise and dropouts take the corruptors' settings at this
        call: a fault that changes them acts from the sweep that ends after it.
        """
        cfg = self.config
        n = self._count
        dist, gid = self._dist[:n], self._gid[:n]
        rng_m = self.chain_range(dist, None)
        # keep: a hit, within the range limits, not on the robot itself (no-hit gid -1 -> False)
        keep = rng_m >= cfg.min_range_m
        keep &= rng_m <= cfg.max_range_m
        keep &= dist >= 0
        keep &= np.take(self._not_self, gid)
        # compress, not fancy indexing (4x faster for N x 3); the product in float64 straight
        # into each float32 column (a broadcast N x 3 product and a block write are slower)
        dirs = np.compress(keep, self._dirs[:n], axis=0)
        r = np.compress(keep, rng_m)
        out = np.empty((len(r), 4), np.float32)
        for j in range(3):
            np.multiply(dirs[:, j], r, out=out[:, j])
        np.take(self.reflectivity, np.compress(keep, gid), out=out[:, 3])
        self._last_keep, self._last_segments = keep, self._segments
        self._segments = []
        self._count = 0
        self._frame_start_k = self._next_k
        return out

    @property
    def last_frame_times(self) -> np.ndarray:
        """Firing time (sim seconds) of each point of the last :meth:`frame`, in its order."""
        segs = self._last_segments
        k = np.concatenate([np.arange(k0, k0 + n) for _, k0, n in segs]) if segs else np.zeros(0, np.int64)
        return np.compress(self._last_keep, k) * (1.0 / self.config.point_rate_hz)

    def step(self, now: float) -> np.ndarray | None:
        """Advance the sweep to sim time ``now``; return the frame when a 1/rate boundary is crossed.

        Points fired up to the boundary go into that frame; the rest start the next one.
        Call at every world tick so the motion distortion follows the robot.
        """
        cfg = self.config
        t_prev = self._next_k / cfg.point_rate_hz
        frame_period = 1.0 / cfg.rate_hz
        boundary = (math.floor(t_prev / frame_period + 1e-9) + 1) * frame_period
        if now + 1e-12 < boundary:
            self.scan_slice(t_prev, now)
            return None
        self.scan_slice(t_prev, boundary)
        out = self.frame()
        self.scan_slice(boundary, now)
        return out
