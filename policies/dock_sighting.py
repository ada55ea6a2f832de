"""Is the dock in view? A cheap detector of the dock's own appearance for policies without a tag.

The learned policy (DVDP) reads no tag and no privileged data, yet the docking state machine's
acquire phase needs it to say when the dock is in view (``dock/policy_event`` ``visible``). The
dock carries two charging plates: saturated orange squares (6 cm) side by side at a fixed spacing
and height, the same on every dock (they mate the robot's own contacts). This module finds them:

1. colour: pixels whose HSV hue, saturation and value fall in the plates' band (the band is wide
   in value, so dim rooms and low light still pass; hue and saturation separate the plates from
   wood, skin-coloured clutter and warm light on walls);
2. blobs: connected components of that mask, a few pixels (a plate at 4 m) to a few thousand
   (at 0.5 m);
3. geometry, from the aligned depth: each blob's median depth gives its 3-D centre in
   ``base_link`` and its metric area (pixels times (depth / focal length) squared); a blob counts
   as a plate only when that area is near a plate's, its box is roughly square and it sits at the
   plates' height; a pair counts as the dock only when the two are alike in area and their
   distance matches the plate spacing. Textured floors and wood grain make many small orange
   blobs, but each is far smaller than a plate at its depth; a single orange object, or two at
   the wrong spacing or height, is not the dock.

Without valid depth on a blob it cannot be placed, so it does not count (a missed sighting keeps
the robot turning; a false one would stop the search at the wrong place). Cost: one colour
conversion, one ``inRange`` and one ``connectedComponentsWithStats`` per frame, about 1-2 ms at
640x480.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DockSightingConfig:
    """Plate geometry (from the robot model: the dock's plates mate its contacts) and colour band."""

    plate_spacing_m: float = 0.12
    """Centre-to-centre distance of the two plates (twice the robot's ``charging_contact_y_m``)."""
    plate_height_m: float = 0.16
    """Height of the plate centres above the floor (the robot's ``charging_contact_z_m``)."""
    hue_range: tuple[int, int] = (11, 26)
    """OpenCV hue (0-180) of the plates' orange under the scenes' lights (rendered: 14-21)."""
    min_saturation: int = 150
    min_value: int = 12
    """Darkest plate pixel counted (HSV value, 0-255). The plates are told apart by hue,
    saturation and the geometry tests, not by brightness: in a room lit at a quarter (the camera
    has no auto-exposure) the plates render at value 25-40, and a floor of 30 found the dock in 15
    of 120 frames facing it; at 12, in 120 of 120. Facing away, the dark frames give 3 false
    sightings in 280 and the nominal ones 1 in 140, as at 30."""
    min_blob_px: int = 3
    max_blob_px: int = 6000
    plate_area_m2: float = 0.0036
    """Face area of one plate (6 cm square)."""
    area_tolerance: tuple[float, float] = (0.35, 2.5)
    """Accepted measured area as fractions of ``plate_area_m2`` (a far plate blurs into its
    surroundings and loses saturated pixels; a near one gains a few from edge shading)."""
    spacing_tolerance: float = 0.35
    """Accepted relative error of the measured spacing (depth noise at 4 m is a few cm)."""
    height_tolerance_m: float = 0.08
    max_range_m: float = 6.0


@dataclass(frozen=True)
class DockSighting:
    """One frame's answer: ``visible``, and where the plates' midpoint is when it is."""

    visible: bool
    range_m: float | None = None
    bearing_rad: float | None = None
    candidates: int = 0
    """Plate-coloured blobs in the frame (for the policy event: why it was not taken)."""


class DockSightingDetector:
    """See the module docstring; ``detect`` is a pure function of its arguments."""

    def __init__(self, config: DockSightingConfig | None = None) -> None:
        self.config = config or DockSightingConfig()

    def detect(
        self, rgb: np.ndarray, depth_m: np.ndarray | None, K: np.ndarray, T_base_camera: np.ndarray
    ) -> DockSighting:
        cfg = self.config
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"DockSightingDetector.detect: rgb must be HxWx3 uint8, got {rgb.shape}")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        lo = np.array([cfg.hue_range[0], cfg.min_saturation, cfg.min_value], dtype=np.uint8)
        hi = np.array([cfg.hue_range[1], 255, 255], dtype=np.uint8)
        mask = cv2.inRange(hsv, lo, hi)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        blobs = [k for k in range(1, n) if cfg.min_blob_px <= stats[k, cv2.CC_STAT_AREA] <= cfg.max_blob_px]
        if len(blobs) < 2 or depth_m is None:
            return DockSighting(False, candidates=len(blobs))
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        T = np.asarray(T_base_camera, dtype=np.float64)
        plates = []
        for k in blobs:
            found = self._plate(k, labels, stats, depth_m, K, T)
            if found is not None:
                plates.append(found)
        best: tuple[float, np.ndarray] | None = None
        for i in range(len(plates)):
            for j in range(i + 1, len(plates)):
                (a, area_a), (b, area_b) = plates[i], plates[j]
                spacing = float(np.linalg.norm(a[:2] - b[:2]))
                err = abs(spacing - cfg.plate_spacing_m) / cfg.plate_spacing_m
                alike = max(area_a, area_b) <= 2.5 * min(area_a, area_b)
                level = abs(a[2] - b[2]) <= 0.5 * cfg.height_tolerance_m
                good = err <= cfg.spacing_tolerance and alike and level
                if good and (best is None or err < best[0]):
                    best = (err, 0.5 * (a + b))
        if best is None:
            return DockSighting(False, candidates=len(blobs))
        mid = best[1]
        return DockSighting(
            True,
            range_m=float(math.hypot(mid[0], mid[1])),
            bearing_rad=float(math.atan2(mid[1], mid[0])),
            candidates=len(blobs),
        )

    def _plate(
        self,
        k: int,
        labels: np.ndarray,
        stats: np.ndarray,
        depth_m: np.ndarray,
        K: np.ndarray,
        T_base_camera: np.ndarray,
    ) -> tuple[np.ndarray, float] | None:
        """(centre in base_link, metric area) of blob ``k`` if it can be a plate, else None."""
        cfg = self.config
        x, y, w, h = (int(stats[k, i]) for i in range(4))
        if not 0.4 <= w / h <= 2.5:  # a plate is square; a stripe of wood grain is not
            return None
        sub = labels[y : y + h, x : x + w] == k
        z = depth_m[y : y + h, x : x + w][sub]
        z = z[np.isfinite(z) & (z > 0.1) & (z < cfg.max_range_m)]
        if len(z) == 0:
            return None
        d = float(np.median(z))
        area = float(stats[k, cv2.CC_STAT_AREA]) * (d / K[0, 0]) * (d / K[1, 1])
        lo, hi = cfg.area_tolerance
        if not lo * cfg.plate_area_m2 <= area <= hi * cfg.plate_area_m2:
            return None
        vs, us = np.nonzero(sub)
        u, v = float(us.mean() + x), float(vs.mean() + y)
        cam = np.array([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d, 1.0])
        point = (T_base_camera @ cam)[:3]
        if abs(point[2] - cfg.plate_height_m) > cfg.height_tolerance_m:
            return None
        return point, area


def default_sighting_config() -> DockSightingConfig:
    """The config for the reference robot: plate spacing and height from its model."""
    try:
        from robots.scout_mini import load_params

        p = load_params()
        return DockSightingConfig(
            plate_spacing_m=2 * p.charging_contact_y_m, plate_height_m=p.charging_contact_z_m
        )
    except Exception:  # robot description not installed: the reference robot's numbers
        return DockSightingConfig()
